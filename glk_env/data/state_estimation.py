"""Velocity, heading and size estimates from recorded positions: causal by default.

A prediction issued at time t may use nothing recorded after t (an online predictor never has
the future). Every estimator here except `"centred"` is causal: the value at a row depends
only on that row and the earlier rows of the same track.

Estimators (`ESTIMATORS`), applied per track and per contiguous run of frames (a gap in the
frame numbers starts a new run, which restarts the estimate):

- `"causal"` (the default): a one-sided local polynomial fit. At sample i of a run the
  positions p_{i-W+1..i} (the last W samples, W = the window in samples, fewer at a run's
  start) are fitted by least squares with a polynomial of order q in time, and the velocity is
  the fit's derivative at the newest sample:

      v_i = sum_{k=0}^{W-1} c_k p_{i-W+1+k},   c = savgol_coeffs(W, q, deriv=1, pos=W-1) / dt

  (`scipy.signal.savgol_coeffs` with `pos=W-1` is exactly that endpoint fit). The default is
  q = `CAUSAL_ORDER` = 1, a local line over the last 0.7 s (W = 21 at 30 fps, 7 at 10 Hz; the
  old filter's window). For q = 1, c_k = 12 (k - (W-1)/2) / (W (W^2 - 1) dt): its noise is
  the old centred filter's (3 cm position noise, 30 fps: 0.03 m/s per axis) and it lags an
  acceleration a by a (W-1) dt / 2 (0.33 s x a). q = 2 removes that lag but is 4 x noisier
  at the endpoint (0.12 m/s) and overshoots an abrupt stop into a reversed velocity (a stopped
  car then looks like one driving backwards). On the shipped synthetic recording the two give
  CV ADE 3.84 m (q = 1) and 3.86 m (q = 2); the choice was made on the noise and overshoot,
  not on those numbers. A run's first samples use the n < W samples seen so far, with the
  order `prefix_order` (1 up to 8 samples); a run's first sample gets zero velocity (nothing
  to difference yet). Chosen over a constant-velocity Kalman filter because it has no noise
  parameters to tune on the scored data and its window is the same knob the old filter had.
- `"centred"`: the previous Savitzky-Golay differentiator centred on each sample
  (`savgol_velocity`): it uses W/2 future samples, and future samples only at a run's start.
  Kept only to reproduce earlier numbers; it is not a valid online estimate.
- `"dataset"`: the file's own velocity columns (AV2 `velocity_x/y`; CitySim `speed` and
  `course`), where a format has them.

Heading (`causal_heading`): the velocity direction where speed > `moving_speed`; elsewhere the
last moving heading of the track held forward, or, before the track first moves, a per-frame
measurement (head-tail axis) when the format has one, else the direction of the (slow)
velocity estimate itself (0 where it is exactly zero).

Sizes (`causal_median`): the running median of the per-frame values seen so far in the track.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = [
    "DEFAULT_ESTIMATOR",
    "ESTIMATORS",
    "causal_heading",
    "causal_median",
    "causal_poly_velocity",
    "check_estimator",
    "prefix_order",
    "savgol_velocity",
]

ESTIMATORS: tuple[str, ...] = ("causal", "centred", "dataset")
DEFAULT_ESTIMATOR = "causal"
CAUSAL_ORDER = 1
"""Order of the causal fit: a local line (see the module docstring for why not 2)."""
CENTRED_ORDER = 2
"""Order of the old centred filter (its derivative equals the centred line's)."""


def check_estimator(name: str, formats_with_columns: bool = True, where: str = "") -> str:
    """`name` when it is one of `ESTIMATORS` (and `"dataset"` is possible), else ValueError."""
    if name not in ESTIMATORS:
        raise ValueError(f"{where}estimator must be one of {list(ESTIMATORS)}, got {name!r}")
    if name == "dataset" and not formats_with_columns:
        raise ValueError(f"{where}estimator 'dataset' needs the file's own speed/heading "
                         "columns, and this file has none")
    return name


def savgol_velocity(
    xy: np.ndarray,
    run_starts: np.ndarray,
    dt: float,
    window: int,
    polyorder: int,
) -> np.ndarray:
    """Velocity of packed tracks by CENTRED Savitzky-Golay differentiation, run by run.

    Not causal (see the module docstring); the `"centred"` estimator.

    Args:
        xy: `[R, 2]` m, positions of all runs, each run contiguous and evenly sampled.
        run_starts: `[K]` int, first row of each run (sorted, starting with 0).
        dt: s, sampling interval inside runs.
        window: samples, the Savitzky-Golay window (made odd; clipped to each run's length).
        polyorder: the fitted polynomial's order.

    Returns:
        `[R, 2]` m/s. Runs shorter than `polyorder + 2` samples use `np.gradient`; runs of one
        sample get zero velocity.
    """
    r = xy.shape[0]
    out = np.zeros((r, 2))
    if r == 0:
        return out
    # imported here: scipy.signal (with scipy.stats) costs ~0.6 s CPU to import, in every
    # process that reads a recording, and only this non-default estimator needs it
    from scipy.signal import savgol_filter

    bounds = np.append(run_starts, r)
    lengths = np.diff(bounds)
    window = max(1, int(window)) | 1
    for start, n in zip(bounds[:-1], lengths, strict=True):
        if n < 2:
            continue
        seg = xy[start : start + n]
        w = min(window, n if n % 2 else n - 1)
        if w > polyorder and w >= 3:
            out[start : start + n] = savgol_filter(
                seg, w, polyorder, deriv=1, delta=dt, axis=0, mode="interp"
            )
        else:
            out[start : start + n] = np.gradient(seg, dt, axis=0)
    return out


def prefix_order(n: int, polyorder: int) -> int:
    """Order of the fit over a run's first n < W samples: 1 up to 8 samples, then up to
    `polyorder` ((n - 1) // 4, at least 1): an endpoint quadratic through few noisy samples
    amplifies the noise (3 samples: 76 x the position noise per sample, in m/s at 30 fps)."""
    return max(1, min(polyorder, (n - 1) // 4))


def _endpoint_coeffs(n: int, q: int, dt: float) -> np.ndarray:
    """`[n]` weights of the last n samples (oldest first) giving the endpoint derivative of a
    polynomial fit of order q (`scipy.signal.savgol_coeffs(n, q, deriv=1, delta=dt,
    pos=n - 1, use="dot")`, written out so that reading a recording does not import
    scipy.signal).

    With u_k = k - (n - 1) (k = 0..n-1, the newest sample at u = 0) and the fit
    p(t) = sum_j a_j (t / dt)^j, the least-squares coefficients are a = pinv(V) x with
    V[k, j] = u_k^j, and p'(0) = a_1 / dt; so c = pinv(V)[1] / dt, the minimum-norm solution
    of V^T c = e_1 / dt.
    """
    q = min(q, n - 1)
    if q < 1:  # a constant (or a single sample) has no slope
        return np.zeros(n)
    u = np.arange(-(n - 1), 1, dtype=float)
    vt = u[None, :] ** np.arange(q + 1, dtype=float)[:, None]  # V^T [q + 1, n]
    rhs = np.zeros(q + 1)
    rhs[1] = 1.0 / dt
    return np.linalg.lstsq(vt, rhs, rcond=None)[0]


def causal_poly_velocity(
    xy: np.ndarray,
    run_starts: np.ndarray,
    dt: float,
    window: int,
    polyorder: int,
) -> np.ndarray:
    """Velocity of packed tracks by a one-sided local polynomial fit over the last samples.

    Args:
        xy: `[R, 2]` m, positions of all runs, each run contiguous and evenly sampled.
        run_starts: `[K]` int, first row of each run (sorted, starting with 0).
        dt: s, sampling interval inside runs.
        window: samples W (>= 2) of the fit, the current one included.
        polyorder: order q (>= 1) of the fitted polynomial over full windows; a run's first
            n < W samples use `prefix_order(n, q)`.

    Returns:
        `[R, 2]` m/s; row i depends only on rows i-W+1..i of its run (causal).
    """
    r = xy.shape[0]
    out = np.zeros((r, 2))
    if r == 0:
        return out
    window = max(2, int(window))
    starts = np.asarray(run_starts, dtype=np.int64)
    bounds = np.append(starts, r)
    lengths = np.diff(bounds)
    # position of each row inside its run: rows with pos >= W-1 get the full window
    pos = np.arange(r) - np.repeat(starts, lengths)
    if r >= window:
        c = _endpoint_coeffs(window, polyorder, dt)
        windows = np.lib.stride_tricks.sliding_window_view(xy, window, axis=0)  # [R-W+1, 2, W]
        full = np.einsum("rcw,w->rc", windows, c)
        rows = np.flatnonzero(pos >= window - 1)
        out[rows] = full[rows - (window - 1)]
    for n in range(2, window):  # a run's n-th sample: fit the n samples seen so far
        rows = np.flatnonzero(pos == n - 1)
        if rows.size == 0:
            continue
        c = _endpoint_coeffs(n, prefix_order(n, polyorder), dt)
        past = rows[:, None] - np.arange(n - 1, -1, -1)[None, :]  # [m, n] oldest first
        out[rows] = np.einsum("mnc,n->mc", xy[past], c)
    return out


def causal_median(values: np.ndarray, track_start: np.ndarray) -> np.ndarray:
    """`[R]` running median of `values [R]` over the rows seen so far in each track.

    Tracks are contiguous; `track_start [R]` marks their first rows. NaN values are skipped;
    rows before a track's first finite value stay NaN.
    """
    if values.shape[0] == 0:
        return values.astype(np.float64)
    track = np.cumsum(track_start) - 1
    series = pd.Series(values.astype(np.float64))
    med = series.groupby(track).expanding(min_periods=1).median()
    return med.reset_index(level=0, drop=True).sort_index().to_numpy(dtype=np.float64)


def causal_heading(
    velocity_heading: np.ndarray,
    moving: np.ndarray,
    track_start: np.ndarray,
    fallback: np.ndarray,
) -> np.ndarray:
    """`[R]` rad: `velocity_heading` where `moving`, else the last moving value of the track
    held forward, else (before the track first moves) `fallback [R]`. Causal."""
    r = moving.shape[0]
    if r == 0:
        return velocity_heading.astype(np.float64)
    track_id = np.cumsum(track_start) - 1
    offset = np.flatnonzero(track_start)
    idx = np.where(moving, np.arange(r), -1)
    last = np.maximum.accumulate(idx)
    last = np.where(last >= offset[track_id], last, -1)  # reset at each track start
    return np.where(last >= 0, velocity_heading[np.clip(last, 0, r - 1)], fallback)
