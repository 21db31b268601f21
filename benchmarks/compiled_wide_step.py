"""Prototype: the whole wide GLK step as a torch twin fused by `torch.compile`, measured
against the numpy kernels it mirrors.

Not part of `run.py`, and not used by the package. It answers the question the N = 10000
write-bound target left open (docs/benchmarks.md): does a compiled step close the gap that
numpy's per-element and per-call costs leave? The twin is `blend._wide_step` with a scalar K
(`_wide_project`, `_wide_finish`, `_cov_step_scalar_soa`) written with torch tensors,
operation for operation in the same order, as two compiled functions per step: the
projection (with the first segment move) and the blend + covariance + output write. Rows
that cross two segments or more in a step walk on in numpy, as in the numpy kernel. Every
run checks that both give the same numbers (they agree to the bit here).

Needs the `agents` extra (torch) and a C++ compiler (inductor's CPU backend).

    .venv/bin/python benchmarks/compiled_wide_step.py [N ...]
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from glk_env.geometry.routes import TIE_TOLERANCE_M2, _locate
from glk_env.predictors import make
from glk_env.predictors.blend import (
    _LOCATE_WALK,
    _SOA_FULL,
    STANDSTILL_SPEED,
    _Lean,
    _wide_step,
    blend_rollout,
)

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from bench_predictors import DT, HORIZON_S, curved_map, curved_scene

# row-major 4x4 positions of the 10 unique entries 00 01 02 03 11 12 13 22 23 33
_UNIQUE = (0, 1, 2, 3, 5, 6, 7, 10, 11, 15)
_FULL = tuple(int(i) for i in _SOA_FULL)  # 4x4 <- 10 unique


def _make_project(window: int) -> Callable[..., tuple[torch.Tensor, ...]]:
    """`_project` for candidates hint-1 .. hint+window-1 (a static count: one loop per
    candidate, so that inductor fuses the whole projection into one pass over the rows)."""
    import torch

    def project(
        mu: torch.Tensor,
        fhint: torch.Tensor,
        cand_t: torch.Tensor,
        sel_t: torch.Tensor,
        base: torch.Tensor,
        lastf: torch.Tensor,
        dt: torch.Tensor,
    ) -> tuple[torch.Tensor, ...]:
        """`_wide_project` and the first segment move of `_wide_finish`.

        Returns `(f [R], s [R], speed [R], cos, sin theta_l [R], more [R])`: f the flat
        segment one move from the projection's, `more` where s_t lies beyond it.
        """
        px, py, vx, vy = mu.unbind(1)
        # (s_{t-1}, d) = PROJECT(p_{t-1}, l): candidates hint-1 .. hint+window-1
        cands, alongs, d2s = [], [], []
        for off in range(-1, window):
            cand = torch.minimum(torch.maximum(fhint + off, base), lastf)
            ax, ay, ux, uy, ln = (cand_t[i][cand] for i in range(5))
            rx = px - ax
            ry = py - ay
            along = rx * ux + ry * uy
            tc = torch.minimum(torch.clamp_min(along, 0.0), ln)
            ex = rx - tc * ux
            ey = ry - tc * uy
            cands.append(cand)
            alongs.append(along)
            d2s.append(ex * ex + ey * ey)
        # the first minimum, then a tie with the next candidate goes to the later segment
        # (see `_project_window`): the numpy kernel's selection, candidate by candidate
        best, j = d2s[0], torch.zeros_like(fhint)
        for i in range(1, window + 1):
            better = d2s[i] < best
            best = torch.where(better, d2s[i], best)
            j = torch.where(better, i, j)
        last = window
        d2_next = d2s[last]
        for i in range(last - 1, -1, -1):  # d2 of candidate min(j + 1, last)
            d2_next = torch.where(j == i, d2s[min(i + 1, last)], d2_next)
        nxt = torch.clamp_max(j + 1, last)
        j = torch.minimum(j + (d2_next <= best + TIE_TOLERANCE_M2).long(), nxt)
        f, along_j = cands[last], alongs[last]
        for i in range(last - 1, -1, -1):
            pick = j == i
            f = torch.where(pick, cands[i], f)
            along_j = torch.where(pick, alongs[i], along_j)
        # chosen segment: ax, ay, ux, uy, s0, lo, hi, s1x, s0x
        foot = torch.minimum(torch.maximum(along_j, sel_t[5][f]), sel_t[6][f])
        s_proj = sel_t[4][f] + foot
        speed = torch.sqrt(vx * vx + vy * vy)  # |v|
        s = s_proj + speed * dt  # s_t = s_{t-1} + |v| dt
        # s_t left the segment: one step (the usual case); `more` rows walk on in numpy
        f_next = f + (s >= sel_t[7][f]).long() - (s < sel_t[8][f]).long()
        more = (s >= sel_t[7][f_next]) | (s < sel_t[8][f_next])
        return f_next, s, speed, sel_t[2][f], sel_t[3][f], more

    return project


def _finish(
    mu: torch.Tensor,
    cov: torch.Tensor,
    f: torch.Tensor,
    s: torch.Tensor,
    speed: torch.Tensor,
    c: torch.Tensor,
    sn: torch.Tensor,
    sel_t: torch.Tensor,
    gain: torch.Tensor,
    noise: torch.Tensor,
    k: torch.Tensor,
    dt: torch.Tensor,
    out_mu: torch.Tensor,
    out_cov: torch.Tensor,
) -> None:
    """The rest of `_wide_finish` and `_cov_step_scalar_soa`, from prior `mu [R, 4]` and
    `cov [R, 16]` into `out_mu [R, 4]` and `out_cov [R, 16]`."""
    import torch

    px, py, vx, vy = mu.unbind(1)
    place = [sel_t[i][f] for i in range(5)]
    # g(mu) = [T_(s,d)->(x,y)(s_t, 0), |v| (cos, sin) theta(s_t)], and per component
    # mu_t = (I - K) A mu + K g(mu) = A mu + K (g - A mu)
    ds = s - place[4]
    a_mu = (px + vx * dt, py + vy * dt, vx, vy)
    g = (place[0] + ds * place[2], place[1] + ds * place[3], place[2] * speed,
         place[3] * speed)
    out_mu.copy_(torch.stack([a + (b - a) * gain[:, i] for i, (a, b) in
                              enumerate(zip(a_mu, g, strict=True))], 1))
    # e = v / |v| of eq. nabla; the lane direction at standstill
    moving = speed > STANDSTILL_SPEED
    inv = 1.0 / torch.where(moving, speed, 1.0)
    ex = torch.where(moving, vx * inv, c)
    ey = torch.where(moving, vy * inv, sn)
    s00, s01, s02, s03, s11, s12, s13, s22, s23, s33 = (cov[:, i] for i in _UNIQUE)
    # M = A blockdiag(P, Q): P = (1-k) I + k u u^T, Q = (1-k) I + k u e^T
    a = 1.0 - k
    kc, ks = k * c, k * sn
    p00, p01, p11 = kc * c + a, kc * sn, ks * sn + a
    q00, q01, q10, q11 = kc * ex + a, kc * ey, ks * ex, ks * ey + a
    # Y11 = P Sigma11 P^T
    t00, t01 = p00 * s00 + p01 * s01, p00 * s01 + p01 * s11
    t10, t11 = p01 * s00 + p11 * s01, p01 * s01 + p11 * s11
    y00, y01, y11 = t00 * p00 + t01 * p01, t00 * p01 + t01 * p11, t10 * p01 + t11 * p11
    # Y12 = P Sigma12 Q^T
    u00, u01 = p00 * s02 + p01 * s12, p00 * s03 + p01 * s13
    u10, u11 = p01 * s02 + p11 * s12, p01 * s03 + p11 * s13
    w00, w01 = u00 * q00 + u01 * q01, u00 * q10 + u01 * q11
    w10, w11 = u10 * q00 + u11 * q01, u10 * q10 + u11 * q11
    # Y22 = Q Sigma22 Q^T
    v00, v01 = q00 * s22 + q01 * s23, q00 * s23 + q01 * s33
    v10, v11 = q10 * s22 + q11 * s23, q10 * s23 + q11 * s33
    z00, z01, z11 = v00 * q00 + v01 * q01, v00 * q10 + v01 * q11, v10 * q10 + v11 * q11
    # A Y A^T + Sigma, A = [[I, dt I], [0, I]]
    dt2 = dt * dt
    unique = (
        y00 + 2.0 * dt * w00 + dt2 * z00 + noise[:, 0],
        y01 + dt * (w01 + w10) + dt2 * z01,
        w00 + dt * z00,
        w01 + dt * z01,
        y11 + 2.0 * dt * w11 + dt2 * z11 + noise[:, 1],
        w10 + dt * z01,
        w11 + dt * z11,
        z00 + noise[:, 2],
        z01,
        z11 + noise[:, 3],
    )
    out_cov.copy_(torch.stack([unique[i] for i in _FULL], 1))


def compiled_rollout(
    lean: _Lean, mu0: np.ndarray, steps: int, spent: dict[str, float]
) -> tuple[np.ndarray, np.ndarray]:
    """`blend_rollout` (no hint, time-major outputs) with steps 1 .. T-1 compiled.

    Returns mean `[T, R, 4]`, cov `[T, R, 4, 4]`; adds the compiled calls' time to `spent`.
    """
    assert lean.wide and lean.work.k_scalar is not None
    r, track, fl = lean.r, lean.track, lean.track.flat
    mean, cov = np.empty((steps, r, 4)), np.empty((steps, r, 4, 4))
    lean.work.soa = np.zeros((10, r))
    # step 0 searches the whole route: the numpy kernel
    fhint = _wide_step(lean, mu0, np.zeros((r, 4, 4)), track.base.copy(), True, mean[0], cov[0])
    project, finish = _COMPILED["project"], _COMPILED["finish"]
    tt = torch.from_numpy
    dt = torch.tensor(lean.dt, dtype=torch.float64)
    k = torch.tensor(lean.work.k_scalar, dtype=torch.float64)
    cand_t, sel_t = (tt(p) for p in fl.planes())
    base, lastf = tt(track.base), tt(lean.lastf)
    gain, noise = tt(lean.gain), tt(np.ascontiguousarray(lean.work.noise_rows))
    mu, sig, hint = tt(mean[0]), tt(cov[0].reshape(r, 16)), tt(fhint)
    for t in range(1, steps):
        t0 = time.perf_counter()
        f, s, speed, c, sn, more = project(mu, hint, cand_t, sel_t, base, lastf, dt)
        spent["project"] += time.perf_counter() - t0
        if bool(more.any()):  # two segments or more in one step: numpy walks on
            todo = np.flatnonzero(more.numpy())
            b, fn = track.base[todo], f.numpy()
            _, fn[todo] = _locate(track.routes, fl, track.rows[todo], b, track.last[todo],
                                  s.numpy()[todo], fn[todo] - b, _LOCATE_WALK)
        mu_t, sig_t = tt(mean[t]), tt(cov[t].reshape(r, 16))
        t0 = time.perf_counter()
        finish(mu, sig, f, s, speed, c, sn, sel_t, gain, noise, k, dt, mu_t, sig_t)
        spent["finish"] += time.perf_counter() - t0
        mu, sig, hint = mu_t, sig_t, f
    return mean, cov


_COMPILED: dict[str, Callable[..., Any]] = {}


def _best_ms(fn: Callable[[], object], repeats: int = 5) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best


def main(sizes: list[int]) -> None:
    torch.set_num_threads(1)  # one core, as numpy
    lane_map = curved_map()
    for n in sizes:
        _measure(n, lane_map)


def _measure(n: int, lane_map: Any) -> None:
    model = make("glk-cv")
    scene = curved_scene(n, lane_map)
    plan = model.plan(scene, HORIZON_S)
    steps = round(HORIZON_S / DT)
    mu0 = np.c_[scene.position, scene.velocity][plan.agent]
    gain, noise = model._row_gains(plan)
    routes, idx = plan.route_batch(), plan.route_index

    def lean() -> _Lean:
        return _Lean(routes, mu0.shape[0], idx, model.window, DT, gain, noise)

    if not _COMPILED:
        t0 = time.perf_counter()
        _COMPILED["project"] = torch.compile(_make_project(model.window), dynamic=True)
        _COMPILED["finish"] = torch.compile(_finish, dynamic=True)
        compiled_rollout(lean(), mu0, steps, {"project": 0.0, "finish": 0.0})
        print(f"first call (compiles both functions): {time.perf_counter() - t0:.1f} s")
    tm = (np.empty((steps, mu0.shape[0], 4)), np.empty((steps, mu0.shape[0], 4, 4)))
    blend_rollout(mu0, routes, DT, steps, gain, noise, route_index=idx,
                  out_mean=tm[0].transpose(1, 0, 2),
                  out_cov=tm[1].transpose(1, 0, 2, 3))
    spent = {"project": 0.0, "finish": 0.0}
    got = compiled_rollout(lean(), mu0, steps, spent)
    same = np.array_equal(got[0], tm[0]) and np.array_equal(got[1], tm[1])
    diff = max(np.abs(got[0] - tm[0]).max(), np.abs(got[1] - tm[1]).max())
    numpy_ms = _best_ms(lambda: blend_rollout(mu0, routes, DT, steps, gain, noise,
                                              route_index=idx))
    spent = {"project": 0.0, "finish": 0.0}
    torch_ms = _best_ms(lambda: compiled_rollout(lean(), mu0, steps, spent))
    calls = 5 * (steps - 1)
    print(f"N = {mu0.shape[0]}: rollout numpy {numpy_ms:.1f} ms, compiled {torch_ms:.1f} ms "
          f"({numpy_ms / torch_ms:.2f}x); per compiled call: project "
          f"{1e6 * spent['project'] / calls:.0f} us, finish "
          f"{1e6 * spent['finish'] / calls:.0f} us; bit-identical {same} "
          f"(max |diff| {diff:.3g})")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [200, 1000, 10000])
