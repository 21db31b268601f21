"""Statistical power of the RL comparison: what difference can n training seeds detect?

The unit of replication is a training seed (one trained policy, its mean evaluation return or
crash rate). Two variants with n seeds each are compared by a two-sided two-sample t-test at
level alpha. With a common across-seed standard deviation sigma, the test statistic for a true
difference delta follows a noncentral t with df = 2n - 2 and noncentrality
`lambda = delta / (sigma sqrt(2 / n))`, so

    power(delta, n) = P(|T_{df, lambda}| > t_{1 - alpha/2, df}).

`min_detectable_difference` solves power = target for delta (the smallest true difference
the experiment finds with that probability); `seeds_needed` the smallest n for a given delta.
A pilot run gives sigma (`pooled_sd` over its variants). For large n both approach the normal
form `delta = (z_{1-alpha/2} + z_power) sigma sqrt(2 / n)`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from scipy import optimize, stats

__all__ = ["min_detectable_difference", "pooled_sd", "seeds_needed", "two_sample_power"]


def _check(sd: float, n: int, alpha: float, power: float | None = None) -> None:
    if not (math.isfinite(sd) and sd >= 0):
        raise ValueError(f"sd must be a finite number >= 0, got {sd!r}")
    if int(n) != n or n < 2:
        raise ValueError(f"n must be an integer >= 2 seeds per variant, got {n!r}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    if power is not None and not alpha < power < 1:
        raise ValueError(f"power must be in (alpha, 1), got {power!r}")


def two_sample_power(delta: float, sd: float, n: int, alpha: float = 0.05) -> float:
    """Power of the two-sided two-sample t-test (n per group, common `sd`) at difference
    `delta` (same unit as `sd`)."""
    _check(sd, n, alpha)
    if sd == 0:
        return 1.0 if delta != 0 else alpha
    df = 2 * n - 2
    ncp = abs(delta) / (sd * math.sqrt(2.0 / n))  # lambda = delta / (sigma sqrt(2/n))
    crit = stats.t.ppf(1.0 - alpha / 2.0, df)
    # P(T < -c | lambda) = P(T > c | -lambda): the sf form stays finite where cdf underflows
    return float(stats.nct.sf(crit, df, ncp) + stats.nct.sf(crit, df, -ncp))


def min_detectable_difference(sd: float, n: int, alpha: float = 0.05,
                              power: float = 0.8) -> float:
    """The smallest |delta| that n seeds per variant detect with probability `power`."""
    _check(sd, n, alpha, power)
    if sd == 0:
        return 0.0
    # 8x the normal form: beyond the t-test's answer even at n = 2 (there about 2x)
    z = stats.norm.ppf(1.0 - alpha / 2.0) + stats.norm.ppf(power)
    upper = 8.0 * z * sd * math.sqrt(2.0 / n)
    return float(optimize.brentq(
        lambda d: two_sample_power(d, sd, n, alpha) - power, 0.0, upper, xtol=1e-12 * sd))


def seeds_needed(delta: float, sd: float, alpha: float = 0.05, power: float = 0.8,
                 max_seeds: int = 10_000) -> int:
    """The smallest n (seeds per variant) with `two_sample_power(delta, sd, n) >= power`."""
    _check(sd, 2, alpha, power)
    if not (math.isfinite(delta) and delta != 0):
        raise ValueError(f"delta must be a finite non-zero difference, got {delta!r}")
    n = 2
    while two_sample_power(delta, sd, n, alpha) < power:
        n += 1
        if n > max_seeds:
            raise ValueError(f"more than {max_seeds} seeds needed for delta={delta}, sd={sd}")
    return n


def pooled_sd(groups: Mapping[str, Sequence[float]]) -> float:
    """Pooled across-seed standard deviation of several variants' per-seed values
    `sqrt(sum_g (n_g - 1) s_g^2 / sum_g (n_g - 1))`; groups with one value add nothing."""
    num, dof = 0.0, 0
    for name, values in groups.items():
        x = np.asarray(values, dtype=np.float64)
        if not np.all(np.isfinite(x)):
            raise ValueError(f"pooled_sd: group {name!r} has a non-finite value")
        if x.size >= 2:
            num += (x.size - 1) * float(np.var(x, ddof=1))
            dof += x.size - 1
    if dof == 0:
        raise ValueError("pooled_sd needs a group with at least two values")
    return math.sqrt(num / dof)
