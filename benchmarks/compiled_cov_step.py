"""Prototype: GLK's covariance step fused by `torch.compile`, against the same step unfused.

Not part of `run.py`. It measures how much a compiled kernel would gain where numpy is bound
by its own per-element and per-call costs (docs/benchmarks.md, "Why the two missed targets
stay missed"). The step is `glk_env.predictors.blend._cov_step_scalar_soa` written with torch
tensors: Sigma_t = M Sigma M^T + Sigma on the 10 unique entries, M = A blockdiag(P, Q).

Needs the `agents` extra (torch) and a C++ compiler (inductor's CPU backend). The first call
compiles, which took 24 s here.

    .venv/bin/python benchmarks/compiled_cov_step.py [N]
"""

from __future__ import annotations

import sys
import time

import numpy as np
import torch

from glk_env.predictors.blend import _cov_step_scalar_soa

K, DT, Q = 0.1, 0.1, 0.18


def cov_step(
    sig: torch.Tensor, c: torch.Tensor, s: torch.Tensor, ex: torch.Tensor, ey: torch.Tensor
) -> torch.Tensor:
    """The arithmetic of `_cov_step_scalar_soa` on `[10, R]` / `[R]` float64 tensors."""
    s00, s01, s02, s03, s11, s12, s13, s22, s23, s33 = sig.unbind(0)
    a = 1.0 - K
    kc, ks = K * c, K * s
    p00, p01, p11 = kc * c + a, kc * s, ks * s + a
    q00, q01, q10, q11 = kc * ex + a, kc * ey, ks * ex, ks * ey + a
    t00, t01 = p00 * s00 + p01 * s01, p00 * s01 + p01 * s11
    t10, t11 = p01 * s00 + p11 * s01, p01 * s01 + p11 * s11
    y00, y01, y11 = t00 * p00 + t01 * p01, t00 * p01 + t01 * p11, t10 * p01 + t11 * p11
    u00, u01 = p00 * s02 + p01 * s12, p00 * s03 + p01 * s13
    u10, u11 = p01 * s02 + p11 * s12, p01 * s03 + p11 * s13
    w00, w01 = u00 * q00 + u01 * q01, u00 * q10 + u01 * q11
    w10, w11 = u10 * q00 + u11 * q01, u10 * q10 + u11 * q11
    v00, v01 = q00 * s22 + q01 * s23, q00 * s23 + q01 * s33
    v10, v11 = q10 * s22 + q11 * s23, q10 * s23 + q11 * s33
    z00, z01, z11 = v00 * q00 + v01 * q01, v00 * q10 + v01 * q11, v10 * q10 + v11 * q11
    dt2 = DT * DT
    return torch.stack([
        y00 + 2.0 * DT * w00 + dt2 * z00 + Q, y01 + DT * (w01 + w10) + dt2 * z01,
        w00 + DT * z00, w01 + DT * z01, y11 + 2.0 * DT * w11 + dt2 * z11 + Q,
        w10 + DT * z01, w11 + DT * z11, z00 + Q, z01, z11 + Q,
    ])


def _best_us(fn, *args, repeats: int = 50) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best * 1e6


def main(n: int = 10_000) -> None:
    torch.set_num_threads(1)  # one core, as numpy
    rng = np.random.default_rng(0)
    arrays = [rng.random((10, n)), *(rng.random(n) for _ in range(4))]
    tensors = [torch.from_numpy(a) for a in arrays]
    noise = np.full((n, 4), Q)
    t0 = time.perf_counter()
    fused = torch.compile(cov_step, dynamic=False)
    got = fused(*tensors)
    compile_s = time.perf_counter() - t0
    want = _cov_step_scalar_soa(*arrays, K, DT, noise)
    print(f"N = {n}: first call (compile) {compile_s:.1f} s, "
          f"max |compiled - numpy| = {np.abs(got.numpy() - want).max():.3g}")
    numpy_us = _best_us(_cov_step_scalar_soa, *arrays, K, DT, noise)
    eager_us = _best_us(cov_step, *tensors)
    fused_us = _best_us(fused, *tensors)
    print(f"per step: numpy {numpy_us:.0f} us, torch eager {eager_us:.0f} us, "
          f"torch.compile {fused_us:.0f} us ({numpy_us / fused_us:.1f}x numpy)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10_000)
