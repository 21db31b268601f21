"""Power analysis of the RL comparison: closed forms and the properties the plan relies on."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from agents.power import (  # noqa: E402
    min_detectable_difference,
    pooled_sd,
    seeds_needed,
    two_sample_power,
)


def test_power_at_zero_difference_is_alpha():
    assert two_sample_power(0.0, 1.0, 10, alpha=0.05) == pytest.approx(0.05, abs=1e-9)


def test_large_n_approaches_the_normal_formula():
    n, sd = 400, 2.0
    z = stats.norm.ppf(0.975) + stats.norm.ppf(0.8)
    assert min_detectable_difference(sd, n) == pytest.approx(z * sd * math.sqrt(2 / n), rel=5e-3)


def test_power_matches_a_simulated_t_test():
    rng = np.random.default_rng(0)
    n, sd, delta = 5, 1.0, 2.0
    a = rng.normal(0.0, sd, (20000, n))
    b = rng.normal(delta, sd, (20000, n))
    p = stats.ttest_ind(a, b, axis=1).pvalue
    assert np.mean(p < 0.05) == pytest.approx(two_sample_power(delta, sd, n), abs=0.01)


@settings(max_examples=40, deadline=None)
@given(sd=st.floats(0.01, 100.0), n=st.integers(2, 60))
def test_detectable_difference_shrinks_with_seeds_and_scales_with_sd(sd, n):
    d = min_detectable_difference(sd, n)
    assert two_sample_power(d, sd, n) == pytest.approx(0.8, abs=1e-6)
    assert min_detectable_difference(sd, n + 1) < d
    assert min_detectable_difference(3.0 * sd, n) == pytest.approx(3.0 * d, rel=1e-6)


@settings(max_examples=30, deadline=None)
@given(ratio=st.floats(0.3, 3.0))
def test_seeds_needed_is_the_first_n_with_enough_power(ratio):
    n = seeds_needed(ratio, 1.0)
    assert two_sample_power(ratio, 1.0, n) >= 0.8
    assert n == 2 or two_sample_power(ratio, 1.0, n - 1) < 0.8


def test_pooled_sd_closed_form():
    assert pooled_sd({"a": [1.0, 3.0], "b": [2.0, 2.0, 2.0], "c": [7.0]}) == pytest.approx(
        math.sqrt((1 * 2.0 + 2 * 0.0) / 3))


@pytest.mark.parametrize(("call", "message"), [
    (lambda: min_detectable_difference(-1.0, 3), "sd must be"),
    (lambda: min_detectable_difference(1.0, 1), "n must be an integer >= 2"),
    (lambda: seeds_needed(0.0, 1.0), "delta must be a finite non-zero"),
    (lambda: pooled_sd({"a": [1.0]}), "at least two values"),
    (lambda: pooled_sd({"a": [1.0, float("nan")]}), "group 'a' has a non-finite"),
])
def test_bad_input_is_named(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_effect_ci_is_welchs_interval():
    from experiments.rl_compare import effect_ci

    a, b = [3.0, 4.0, 5.0], [1.0, 1.5, 2.5]
    diff, lo, hi = effect_ci(a, b)
    ci = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert diff == pytest.approx(np.mean(a) - np.mean(b))
    assert (lo, hi) == pytest.approx((ci.low, ci.high))
    assert lo < diff < hi
    d1, lo1, hi1 = effect_ci([2.0], [1.0, 2.0])
    assert d1 == pytest.approx(0.5) and math.isnan(lo1) and math.isnan(hi1)


def test_power_rows_pool_the_variants_of_each_env():
    from experiments.rl_compare import power_rows

    rows = [{"env": "e", "variant": v, "return": r, "crashed": c}
            for v, r, c in (("base", 1.0, 0.0), ("base", 3.0, 0.5), ("+cv", 2.0, 0.0),
                            ("+cv", 2.0, 0.5))]
    (p,) = power_rows(rows, seeds=(3, 10))
    assert p["return_sd"] == pytest.approx(pooled_sd({"a": [1.0, 3.0], "b": [2.0, 2.0]}))
    assert p["return_mde_3"] == pytest.approx(min_detectable_difference(p["return_sd"], 3))
    assert p["return_mde_10"] < p["return_mde_3"]
    assert p["crashed_sd"] == pytest.approx(math.sqrt(0.125))
