"""Oriented-box overlap by the separating axis theorem (SAT), batched.

A box is its centre `(x, y)` (m), heading `theta` (rad, counter-clockwise from +x, along the
box's length) and size `(length, width)` (m). Two convex boxes are disjoint iff one of the four
edge normals (two per box) separates their projections:

    |(c_b - c_a) . k| >= r_a(k) + r_b(k),   r(k) = L/2 |u . k| + W/2 |n . k|

with `u = (cos theta, sin theta)` and `n = (-sin theta, cos theta)` the box's own axes. Boxes that
only touch (equality) count as not overlapping. `boxes_overlap` is the batched numpy SAT (the
spec); `ego_overlaps` runs the same operations for the ego against a scene in one compiled loop
(`backend="numpy"` keeps the numpy path).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from glk_env.scene import Scene

__all__ = [
    "DEFAULT_VEHICLE_SIZE",
    "box_corners",
    "boxes_overlap",
    "ego_overlaps",
    "fill_sizes",
]

DEFAULT_VEHICLE_SIZE = (5.0, 2.0)  # m (length, width), highway-env's Vehicle.LENGTH / WIDTH


def fill_sizes(size: np.ndarray) -> np.ndarray:
    """`[N, 2]` (length, width) m with NaN or non-positive entries replaced by the defaults."""
    size = np.array(size, dtype=np.float64, copy=True).reshape(-1, 2)
    default = np.asarray(DEFAULT_VEHICLE_SIZE)
    bad = ~(np.isfinite(size) & (size > 0))
    return np.where(bad, default, size)


def box_corners(center: np.ndarray, heading: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Corners of boxes: center `[..., 2]` m, heading `[...]` rad, size `[..., 2]` m.

    Returns `[..., 4, 2]` m in counter-clockwise order: front-right, front-left, rear-left,
    rear-right.
    """
    center = np.asarray(center, dtype=np.float64)
    heading = np.asarray(heading, dtype=np.float64)
    size = np.asarray(size, dtype=np.float64)
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    half_l = 0.5 * size[..., 0:1]
    half_w = 0.5 * size[..., 1:2]
    sl = np.array([1.0, 1.0, -1.0, -1.0])
    sw = np.array([-1.0, 1.0, 1.0, -1.0])
    lx = sl * half_l
    wy = sw * half_w
    x = center[..., 0:1] + lx * c - wy * s
    y = center[..., 1:2] + lx * s + wy * c
    return np.stack([x, y], axis=-1)


def boxes_overlap(
    center_a: np.ndarray,
    heading_a: np.ndarray,
    size_a: np.ndarray,
    center_b: np.ndarray,
    heading_b: np.ndarray,
    size_b: np.ndarray,
) -> np.ndarray:
    """Whether box a overlaps box b, broadcast over the leading dimensions.

    Args:
        center_a, center_b: `[..., 2]` m.
        heading_a, heading_b: `[...]` rad.
        size_a, size_b: `[..., 2]` (length, width) m, finite and > 0 (see `fill_sizes`).

    Returns:
        `[...]` bool, True where the interiors intersect (SAT over the four edge normals).
    """
    ca = np.asarray(center_a, dtype=np.float64)
    cb = np.asarray(center_b, dtype=np.float64)
    ha = np.asarray(heading_a, dtype=np.float64)
    hb = np.asarray(heading_b, dtype=np.float64)
    sa = np.asarray(size_a, dtype=np.float64)
    sb = np.asarray(size_b, dtype=np.float64)
    dx = cb[..., 0] - ca[..., 0]
    dy = cb[..., 1] - ca[..., 1]
    cos_a, sin_a = np.cos(ha), np.sin(ha)
    cos_b, sin_b = np.cos(hb), np.sin(hb)
    la, wa = 0.5 * sa[..., 0], 0.5 * sa[..., 1]
    lb, wb = 0.5 * sb[..., 0], 0.5 * sb[..., 1]
    # |u_a . u_b| = |cos(ha - hb)|, |u_a . n_b| = |n_a . u_b| = |sin(ha - hb)|
    cd = np.abs(cos_a * cos_b + sin_a * sin_b)
    sd = np.abs(sin_a * cos_b - cos_a * sin_b)
    # axis u_a: r_a = la, r_b = lb |cos| + wb |sin|
    sep = np.abs(dx * cos_a + dy * sin_a) >= la + lb * cd + wb * sd
    # axis n_a: r_a = wa, r_b = lb |sin| + wb |cos|
    sep |= np.abs(-dx * sin_a + dy * cos_a) >= wa + lb * sd + wb * cd
    # axis u_b: r_b = lb, r_a = la |cos| + wa |sin|
    sep |= np.abs(dx * cos_b + dy * sin_b) >= lb + la * cd + wa * sd
    # axis n_b: r_b = wb, r_a = la |sin| + wa |cos|
    sep |= np.abs(-dx * sin_b + dy * cos_b) >= wb + la * sd + wa * cd
    return ~sep


@njit(cache=True, nogil=True)
def _ego_overlaps_kernel(pos: np.ndarray, cos_h: np.ndarray, sin_h: np.ndarray,
                         size: np.ndarray) -> np.ndarray:
    """Rows i >= 1 whose box overlaps row 0's: the circumscribed-circle prefilter, then the
    four SAT axes in `boxes_overlap`'s operation order. pos `[N, 2]` m, cos_h / sin_h `[N]`
    of the headings, size `[N, 2]` m."""
    out = np.empty(max(pos.shape[0] - 1, 0), np.int64)
    count = 0
    reach0 = math.hypot(size[0, 0], size[0, 1])
    cos_a, sin_a = cos_h[0], sin_h[0]
    la, wa = 0.5 * size[0, 0], 0.5 * size[0, 1]
    for i in range(1, pos.shape[0]):
        dx, dy = pos[i, 0] - pos[0, 0], pos[i, 1] - pos[0, 1]
        reach = 0.5 * (reach0 + math.hypot(size[i, 0], size[i, 1]))
        if not dx * dx + dy * dy < reach * reach:
            continue
        cos_b, sin_b = cos_h[i], sin_h[i]
        lb, wb = 0.5 * size[i, 0], 0.5 * size[i, 1]
        cd = abs(cos_a * cos_b + sin_a * sin_b)
        sd = abs(sin_a * cos_b - cos_a * sin_b)
        sep = abs(dx * cos_a + dy * sin_a) >= la + lb * cd + wb * sd
        sep = sep or abs(-dx * sin_a + dy * cos_a) >= wa + lb * sd + wb * cd
        sep = sep or abs(dx * cos_b + dy * sin_b) >= lb + la * cd + wa * sd
        sep = sep or abs(-dx * sin_b + dy * cos_b) >= wb + la * sd + wa * cd
        if not sep:
            out[count] = i
            count += 1
    return out[:count].copy()


def ego_overlaps(scene: Scene, backend: str = "numba") -> np.ndarray:
    """`[C]` int64 rows of `scene` whose box overlaps the ego's (row 0), ascending.

    Only the vehicles within the sum of the two boxes' half diagonals of the ego can overlap
    it (the boxes' circumscribed circles must meet); SAT decides for those few. `backend`:
    "numba" (one compiled loop; the headings' cos and sin from numpy, as in `boxes_overlap`)
    or "numpy" (`boxes_overlap` on the prefiltered rows).
    """
    if backend not in ("numba", "numpy"):
        raise ValueError(f"ego_overlaps: backend must be 'numba' or 'numpy', got {backend!r}")
    if scene.num_agents < 2:
        return np.zeros(0, dtype=np.int64)
    pos, size = scene.position, scene.size
    if backend == "numba":
        head = np.asarray(scene.heading, dtype=np.float64)
        return _ego_overlaps_kernel(np.asarray(pos, dtype=np.float64), np.cos(head),
                                    np.sin(head), np.asarray(size, dtype=np.float64))
    d = pos[1:] - pos[0]
    reach = 0.5 * (np.hypot(*size[0]) + np.hypot(size[1:, 0], size[1:, 1]))
    near = np.flatnonzero(np.einsum("ij,ij->i", d, d) < reach * reach) + 1
    if near.size == 0:
        return near
    hit = boxes_overlap(pos[0], scene.heading[0], size[0],
                        pos[near], scene.heading[near], size[near])
    return near[np.asarray(hit, dtype=bool)]
