"""Sorted-error plots (paper, Section "Metrics"), drawn with matplotlib's Agg canvas to PNG.

- Sorted error curve: "Viewing all prediction errors (instead of a single average)": every
  model's per-prediction errors sorted ascending, one line per model.
- Paired sorted error curve: "select a single algorithm to establish the sorting order": every
  model's errors ordered by the reference model's ascending errors (the paper uses LS-CV), so a
  point at rank k compares the models on the same prediction.

The figures are built on a `matplotlib.figure.Figure` with its own Agg canvas, so importing this
module never changes the global matplotlib backend and needs no display.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["paired_order", "paired_sorted_error_curve", "sorted_error_curve", "sorted_errors"]


def sorted_errors(errors: np.ndarray) -> np.ndarray:
    """`[K]` the finite entries of `errors [P]` in ascending order (K <= P)."""
    values = np.asarray(errors, dtype=np.float64).ravel()
    return np.sort(values[np.isfinite(values)])


def paired_order(reference: np.ndarray) -> np.ndarray:
    """`[K]` indices of the finite entries of `reference [P]`, by ascending reference error.

    Ties keep the original order (stable sort), so the order is reproducible.
    """
    values = np.asarray(reference, dtype=np.float64).ravel()
    idx = np.flatnonzero(np.isfinite(values))
    return idx[np.argsort(values[idx], kind="stable")]


def _x_axis(k: int, x: str) -> np.ndarray:
    if x == "fraction":
        return (np.arange(k) + 0.5) / max(k, 1)
    if x == "rank":
        return np.arange(k, dtype=np.float64)
    raise ValueError(f"x must be 'fraction' or 'rank', got {x!r}")


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, format="png", dpi=120)
    return path


def _new_axes(title: str, ylabel: str, x: str, logy: bool):
    fig = Figure(figsize=(7.0, 4.5), layout="constrained")
    ax = fig.add_subplot()
    ax.set_title(title)
    ax.set_xlabel("fraction of predictions" if x == "fraction" else "rank")
    ax.set_ylabel(ylabel)
    if logy:
        ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    return fig, ax


def sorted_error_curve(
    errors: Mapping[str, np.ndarray],
    path: str | Path,
    *,
    title: str = "Sorted errors",
    ylabel: str = "error (m)",
    x: str = "fraction",
    logy: bool = False,
) -> Path:
    """Write a PNG with one ascending curve per model; returns the path.

    Args:
        errors: model name -> `[P]` per-prediction errors, m (NaN entries are left out; models
            may have different P).
        path: PNG file to write (parent directories are created).
        x: "fraction" (rank / P, comparable across models) or "rank".
        logy: logarithmic error axis.

    An empty mapping or all-NaN errors give an empty (but valid) plot.
    """
    _x_axis(0, x)
    fig, ax = _new_axes(title, ylabel, x, logy)
    for name, values in errors.items():
        ys = sorted_errors(values)
        if ys.size:
            ax.plot(_x_axis(ys.size, x), ys, label=f"{name} (n={ys.size})", linewidth=1.4)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left")
    return _save(fig, path)


def paired_sorted_error_curve(
    errors: Mapping[str, np.ndarray],
    reference: str,
    path: str | Path,
    *,
    title: str | None = None,
    ylabel: str = "error (m)",
    x: str = "fraction",
    logy: bool = False,
) -> Path:
    """Write a PNG of every model's errors ordered by `reference`'s ascending errors.

    Args:
        errors: model name -> `[P]` per-prediction errors, m, all aligned (entry p of every
            array is the same prediction). Entries where the reference is NaN are left out;
            NaN entries of other models leave gaps.
        reference: the model giving the order (must be a key of `errors`).
        path: PNG file to write.

    Raises:
        ValueError: when `reference` is missing or the arrays have different lengths.
    """
    if reference not in errors:
        raise ValueError(f"reference model {reference!r} not among {sorted(errors)}")
    sizes = {name: np.asarray(v).size for name, v in errors.items()}
    if len(set(sizes.values())) > 1:
        raise ValueError(f"paired errors must all have the same length, got {sizes}")
    _x_axis(0, x)
    order = paired_order(errors[reference])
    fig, ax = _new_axes(title or f"Errors sorted by {reference}", ylabel, x, logy)
    xs = _x_axis(order.size, x)
    for name, values in errors.items():
        if name == reference:
            continue
        ys = np.asarray(values, dtype=np.float64).ravel()[order]
        ax.plot(xs, ys, linestyle="none", marker=".", markersize=2.5, alpha=0.6, label=name)
    ys_ref = np.asarray(errors[reference], dtype=np.float64).ravel()[order]
    ax.plot(xs, ys_ref, color="black", linewidth=1.6, label=f"{reference} (reference)")
    if order.size:
        ax.legend(loc="upper left", markerscale=4)
    return _save(fig, path)
