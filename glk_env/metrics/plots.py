"""Sorted-error plots (paper, Section "Metrics"), drawn with matplotlib's Agg canvas to PNG.

- Sorted error curve: "Viewing all prediction errors (instead of a single average)": every
  model's per-prediction errors sorted ascending, one line per model.
- Paired sorted error curve: "select a single algorithm to establish the sorting order": every
  model's errors ordered by the reference model's ascending errors (the paper uses LS-CV), so a
  point at rank k compares the models on the same prediction. Above `DOTS_UP_TO` predictions
  the other models are drawn as a rolling median with its 25-75 % band instead of dots, which
  pile up into an unreadable cloud.
- Paired error density: per other model, a hexbin of (reference error, model error) with the
  diagonal: below it the model beats the reference on that very prediction.

Every figure draws a model with the same colour and line style, from one mapping
(`model_style`): the colour names the model, the line style its family (solid: constant
velocity motion, dashed: IDM, dotted: multi-modal).

The figures are built on a `matplotlib.figure.Figure` with its own Agg canvas, so importing this
module never changes the global matplotlib backend and needs no display.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

__all__ = [
    "DOTS_UP_TO",
    "MODEL_STYLES",
    "model_style",
    "paired_error_density",
    "paired_order",
    "paired_sorted_error_curve",
    "rolling_quantiles",
    "sorted_error_curve",
    "sorted_errors",
]

# model -> (colour, line style); read-only. Colour: the model; style: its family.
MODEL_STYLES: Mapping[str, tuple[str, str]] = MappingProxyType({
    "cv": ("#1f77b4", "-"),  # blue
    "cv-turn": ("#17becf", "-"),  # cyan
    "ls-cv": ("#ff7f0e", "-"),  # orange
    "glk-cv": ("#2ca02c", "-"),  # green
    "ls-idm": ("#d62728", "--"),  # red
    "glk-idm": ("#9467bd", "--"),  # purple
    "ls-cv-mm": ("#bcbd22", ":"),  # olive
    "glk-cv-mm": ("#8c564b", ":"),  # brown
    "ls-idm-mm": ("#e377c2", "-."),  # pink
    "glk-idm-mm": ("#7f7f7f", "-."),  # grey
    "oracle": ("#000000", "-."),  # black: the true future (agents.controls registers it)
})
# colours for names outside MODEL_STYLES (picked by a hash of the name, so stable everywhere)
_SPARE = ("#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173", "#3182bd", "#e6550d",
          "#31a354", "#756bb1", "#636363")
_SPARE_STYLES = ("-", "--", ":", "-.")

DOTS_UP_TO = 300
"""Paired sorted curves draw single predictions as dots up to this many, else rolling bands."""


def model_style(name: str) -> dict[str, Any]:
    """`{"color", "linestyle"}` of a model in every figure (matplotlib keyword arguments).

    Registry names have fixed entries (`MODEL_STYLES`); any other name gets a colour and style
    from a CRC-32 of the name, so it too is drawn alike in every figure and every run.
    """
    if name in MODEL_STYLES:
        color, style = MODEL_STYLES[name]
    else:
        h = zlib.crc32(name.encode("utf-8"))
        color, style = _SPARE[h % len(_SPARE)], _SPARE_STYLES[(h // len(_SPARE)) % 4]
    return {"color": color, "linestyle": style}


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


def rolling_quantiles(values: np.ndarray, window: int, qs: tuple[float, ...]) -> np.ndarray:
    """`[Q, K]` quantiles `qs` of `values [K]` over a centred window of `window` entries.

    Entry k summarises `values[k - window // 2 : k - window // 2 + window]` (cut at the ends),
    NaN entries left out (NaN where a window holds none); linear interpolation between order
    statistics, as `np.nanquantile`.
    """
    import pandas as pd

    if int(window) != window or window < 1:
        raise ValueError(f"window must be an integer >= 1, got {window!r}")
    series = pd.Series(np.asarray(values, dtype=np.float64).ravel())
    roll = series.rolling(int(window), center=True, min_periods=1)
    return np.stack([roll.quantile(q).to_numpy() for q in qs]) if qs else np.zeros((0, 0))


def _x_axis(k: int, x: str) -> np.ndarray:
    if x == "fraction":
        return (np.arange(k) + 0.5) / max(k, 1)
    if x == "rank":
        return np.arange(k, dtype=np.float64)
    raise ValueError(f"x must be 'fraction' or 'rank', got {x!r}")


def _x_label(x: str, by: str) -> str:
    if x == "fraction":
        return f"fraction of predictions, sorted by {by} (0 = smallest)"
    return f"rank of the prediction, sorted by {by}"


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, format="png", dpi=120)
    return path


def _new_axes(title: str, ylabel: str, xlabel: str, logy: bool):
    fig = Figure(figsize=(7.0, 4.5), layout="constrained")
    ax = fig.add_subplot()
    ax.set_title(title)
    ax.set_xlabel(xlabel)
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
    """Write a PNG with one ascending curve per model (`model_style`); returns the path.

    Args:
        errors: model name -> `[P]` per-prediction errors, m (NaN entries are left out; models
            may have different P).
        path: PNG file to write (parent directories are created).
        ylabel: the error axis' label, with its unit.
        x: "fraction" (rank / P, comparable across models) or "rank".
        logy: logarithmic error axis.

    An empty mapping or all-NaN errors give an empty (but valid) plot.
    """
    _x_axis(0, x)
    fig, ax = _new_axes(title, ylabel, _x_label(x, "each model's own error"), logy)
    for name, values in errors.items():
        ys = sorted_errors(values)
        if ys.size:
            ax.plot(_x_axis(ys.size, x), ys, label=f"{name} (n={ys.size})", linewidth=1.5,
                    **model_style(name))
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left")
    return _save(fig, path)


def _check_paired(errors: Mapping[str, np.ndarray], reference: str) -> None:
    if reference not in errors:
        raise ValueError(f"reference model {reference!r} not among {sorted(errors)}")
    sizes = {name: np.asarray(v).size for name, v in errors.items()}
    if len(set(sizes.values())) > 1:
        raise ValueError(f"paired errors must all have the same length, got {sizes}")


def paired_sorted_error_curve(
    errors: Mapping[str, np.ndarray],
    reference: str,
    path: str | Path,
    *,
    title: str | None = None,
    ylabel: str = "error (m)",
    x: str = "fraction",
    logy: bool = False,
    dots_up_to: int = DOTS_UP_TO,
) -> Path:
    """Write a PNG of every model's errors ordered by `reference`'s ascending errors.

    The reference is its sorted curve. The other models are dots (one per prediction) up to
    `dots_up_to` predictions; beyond, a rolling median over a window of `max(25, K // 40)`
    predictions with its 25-75 % band (`rolling_quantiles`), in each model's own style.

    Args:
        errors: model name -> `[P]` per-prediction errors, m, all aligned (entry p of every
            array is the same prediction). Entries where the reference is NaN are left out;
            NaN entries of other models leave gaps.
        reference: the model giving the order (must be a key of `errors`).
        path: PNG file to write.

    Raises:
        ValueError: when `reference` is missing or the arrays have different lengths.
    """
    _check_paired(errors, reference)
    _x_axis(0, x)
    order = paired_order(errors[reference])
    fig, ax = _new_axes(title or f"Errors sorted by {reference}", ylabel,
                        _x_label(x, f"{reference}'s error"), logy)
    xs = _x_axis(order.size, x)
    ys_ref = np.asarray(errors[reference], dtype=np.float64).ravel()[order]
    # the reference first, so the other models' lines stay visible on top of it
    ax.plot(xs, ys_ref, linewidth=3.0, alpha=0.55, label=f"{reference} (reference)",
            **model_style(reference))
    window = max(25, order.size // 40)
    dots = order.size <= dots_up_to
    for name, values in errors.items():
        if name == reference:
            continue
        ys = np.asarray(values, dtype=np.float64).ravel()[order]
        style = model_style(name)
        if dots:
            ax.plot(xs, ys, linestyle="none", marker=".", markersize=3.5, alpha=0.7,
                    color=style["color"], label=name)
            continue
        lo, mid, hi = rolling_quantiles(ys, window, (0.25, 0.5, 0.75))
        ax.fill_between(xs, lo, hi, color=style["color"], alpha=0.18, linewidth=0)
        ax.plot(xs, mid, linewidth=1.4, label=f"{name} (median, 25-75 %)", **style)
    if order.size:
        ax.legend(loc="upper left", markerscale=3)
        if not dots:
            ax.text(0.99, 0.02, f"rolling window: {window} predictions", ha="right",
                    va="bottom", fontsize=8, transform=ax.transAxes)
    return _save(fig, path)


def paired_error_density(
    errors: Mapping[str, np.ndarray],
    reference: str,
    path: str | Path,
    *,
    title: str | None = None,
    label: str = "error",
    unit: str = "m",
    quantile: float = 0.995,
    gridsize: int = 40,
    log: bool = True,
) -> Path:
    """Write a PNG with one hexbin panel per other model: the reference's error (x) against
    the model's (y) on the same prediction, log-scaled counts, and the diagonal `y = x`.

    Below the diagonal the model beats the reference; each panel says on what share of the
    predictions it is lower and higher (the rest are ties). Both axes end at the `quantile` of
    all finite errors (a few huge misses would squeeze the bulk into a corner); the panel
    counts the predictions beyond. With `log` (default: errors are heavy-tailed, most of them
    small) both axes are logarithmic from the `1 - quantile` quantile of the positive errors;
    smaller errors (exact zeros too) sit on that lower edge.

    Args:
        errors: model name -> `[P]` per-prediction errors, aligned as for
            `paired_sorted_error_curve`; pairs with a NaN are left out.
        reference: the model on the x axis.
        path: PNG file to write.
        label, unit: the axis labels read "<model> <label> (<unit>)".
        quantile: in (0.5, 1], where the axes end.
        gridsize: hexagons across an axis.
        log: logarithmic axes.

    Raises:
        ValueError: when `reference` is missing, the arrays have different lengths, or
            `quantile` is outside (0, 1].
    """
    _check_paired(errors, reference)
    if not (0.5 < quantile <= 1.0):
        raise ValueError(f"quantile must be in (0.5, 1], got {quantile!r}")
    others = [n for n in errors if n != reference]
    cols = max(1, min(3, len(others)))
    rows = max(1, -(-len(others) // cols))
    fig = Figure(figsize=(3.6 * cols + 0.8, 3.4 * rows + 0.5), layout="constrained")
    fig.suptitle(title or f"{label} against {reference}'s, per prediction")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    ref = np.asarray(errors[reference], dtype=np.float64).ravel()
    finite = [v[np.isfinite(v)] for v in (np.asarray(e, dtype=np.float64) for e in
                                          errors.values())]
    pooled = np.concatenate(finite) if finite else np.zeros(0)
    top = float(np.quantile(pooled, quantile)) if pooled.size else 1.0
    top = top if top > 0 else 1.0
    positive = pooled[pooled > 0]
    bottom = 0.0
    if log:
        bottom = float(np.quantile(positive, 1.0 - quantile)) if positive.size else 1e-3
        bottom = min(bottom, 0.1 * top) if bottom > 0 else 1e-3 * top
    drawn = []
    for ax, name in zip(axes, others, strict=False):
        ys = np.asarray(errors[name], dtype=np.float64).ravel()
        hexes = _density_panel(ax, ref, ys, (reference, name), (bottom, top),
                               f"{label} ({unit})", gridsize, log)
        if hexes is not None:
            drawn.append(hexes)
    for ax in axes[len(others):]:
        ax.set_axis_off()
    if drawn:
        # one colour scale for every panel, so that the single colour bar reads them all
        most = max(float(np.max(h.get_array())) for h in drawn)
        for h in drawn:
            h.set_clim(1.0, max(most, 2.0))
        fig.colorbar(drawn[0], ax=list(axes[: len(others)]), label="predictions per hexagon",
                     shrink=0.9)
    return _save(fig, path)


def _density_panel(ax: Any, ref: np.ndarray, ys: np.ndarray, names: tuple[str, str],
                   limits: tuple[float, float], axis_label: str, gridsize: int,
                   log: bool) -> Any:
    """One panel of `paired_error_density`: hexbin of `(ref, ys)` [P] m within `limits`,
    the diagonal, labels and the share of wins; returns the hexbin (None when empty)."""
    reference, name = names
    bottom, top = limits
    scale = "log" if log else "linear"
    ok = np.isfinite(ref) & np.isfinite(ys)
    xr, yr = ref[ok], ys[ok]
    inside = (xr <= top) & (yr <= top)
    hexes = None
    if np.any(inside):
        # hexbin's extent is in axis units: log10 of the errors on log axes
        ext = np.log10([bottom, top, bottom, top]) if log else np.array([0.0, top, 0.0, top])
        hexes = ax.hexbin(np.maximum(xr[inside], bottom), np.maximum(yr[inside], bottom),
                          gridsize=gridsize, cmap="viridis", extent=tuple(ext), mincnt=1,
                          norm=LogNorm(), linewidths=0.0, xscale=scale, yscale=scale)
    ax.plot([bottom, top], [bottom, top], color="black", linestyle="--", linewidth=1.0)
    ax.set_xscale(scale)
    ax.set_yscale(scale)
    ax.set_xlim(bottom, top)
    ax.set_ylim(bottom, top)
    ax.set_aspect("equal")
    ax.set_xlabel(f"{reference} {axis_label}")
    ax.set_ylabel(f"{name} {axis_label}")
    ax.set_title(name, color=model_style(name)["color"], fontweight="bold")
    n = int(xr.size)
    if n:
        lower, higher = float(np.mean(yr < xr)), float(np.mean(yr > xr))
        note = f"n={n}; {name} lower on {100.0 * lower:.0f} %,\nhigher on {100.0 * higher:.0f} %"
        if not np.all(inside):
            note += f"\n{int(np.count_nonzero(~inside))} beyond the axes"
    else:
        note = "no pairs"
    ax.text(0.03, 0.97, note, ha="left", va="top", fontsize=8, transform=ax.transAxes,
            bbox={"facecolor": "white", "alpha": 0.8, "linewidth": 0})
    return hexes
