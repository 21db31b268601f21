"""IDM closed forms and finiteness (glk_env.predictors.idm)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.predictors.idm import (
    MAX_DECEL,
    PARAM_NAMES,
    IDMParams,
    desired_gap,
    equilibrium_gap,
    idm_acceleration,
    idm_speed_step,
)

P = IDMParams(v0=20.0, s0=2.0, s1=1.0, T=1.5, a_max=1.0, b=4.0)


def test_desired_gap_by_hand() -> None:
    # s* = 2 + 1 sqrt(10/20) + 10 * 1.5 + 10 (10 - 8) / (2 sqrt(1 * 4)) = 22 + sqrt(0.5)
    assert desired_gap(10.0, 8.0, P) == pytest.approx(22.0 + np.sqrt(0.5), abs=1e-12)
    s_star = 22.0 + np.sqrt(0.5)
    a = 1.0 * (1.0 - 0.5**4 - (s_star / 30.0) ** 2)
    assert idm_acceleration(10.0, 30.0, 8.0, P) == pytest.approx(a, abs=1e-12)


def test_desired_gap_as_printed_or_clipped_behind_a_faster_leader() -> None:
    # leader 20 m/s ahead of a 10 m/s follower:
    # s* = 2 + sqrt(0.5) + 15 + 10 (10 - 20) / (2 sqrt(4)) = 17 + sqrt(0.5) - 25 < 0
    printed = 17.0 + np.sqrt(0.5) - 25.0
    assert desired_gap(10.0, 20.0, P) == pytest.approx(printed, abs=1e-12)
    assert desired_gap(10.0, 20.0, P, clip=True) == 0.0
    gap = 30.0
    # the paper's form squares the negative s*: it brakes more than the free road does
    a_printed = 1.0 * (1.0 - 0.5**4 - (printed / gap) ** 2)
    assert idm_acceleration(10.0, gap, 20.0, P) == pytest.approx(a_printed, abs=1e-12)
    # max(0, s*): the interaction term vanishes, the free-road acceleration remains
    clipped = idm_acceleration(10.0, gap, 20.0, P, clip_desired_gap=True)
    assert clipped == pytest.approx(1.0 - 0.5**4, abs=1e-12)
    # where s* >= 0 the option changes nothing
    assert idm_acceleration(10.0, gap, 8.0, P, clip_desired_gap=True) == idm_acceleration(
        10.0, gap, 8.0, P
    )


@pytest.mark.parametrize("v", [0.0, 5.0, 10.0, 19.0, 25.0])
def test_free_road_limit(v: float) -> None:
    # huge gap: a -> a_max [1 - (v/v0)^4]
    a = idm_acceleration(v, 1e12, v, P)
    assert a == pytest.approx(P.a_max * (1.0 - (v / P.v0) ** 4), abs=1e-9)


@pytest.mark.parametrize("v", [0.5, 5.0, 10.0, 15.0, 19.9])
def test_equilibrium_gap_gives_zero_acceleration(v: float) -> None:
    s_star = P.s0 + P.s1 * np.sqrt(v / P.v0) + v * P.T
    s_e = s_star / np.sqrt(1.0 - (v / P.v0) ** 4)
    assert equilibrium_gap(v, P) == pytest.approx(s_e, rel=1e-12)
    assert idm_acceleration(v, s_e, v, P) == pytest.approx(0.0, abs=1e-12)
    assert idm_acceleration(v, 1.1 * s_e, v, P) > 0
    assert idm_acceleration(v, 0.9 * s_e, v, P) < 0


def test_equilibrium_gap_infinite_at_desired_speed() -> None:
    assert np.isinf(equilibrium_gap(25.0, P))


def test_braking_behind_stopped_leader_stronger_closer() -> None:
    gaps = np.array([40.0, 30.0, 20.0, 15.0])
    a = idm_acceleration(10.0, gaps, 0.0, P)
    assert np.all(a < 0)
    assert np.all(np.diff(a) < 0)  # closer -> stronger braking
    assert idm_acceleration(10.0, 1.0, 0.0, P) == -MAX_DECEL  # floored
    assert idm_acceleration(10.0, -3.0, 0.0, P) == -MAX_DECEL  # overlap: finite, floored


def test_has_leader_mask_keeps_speed_constant() -> None:
    a = idm_acceleration(np.array([0.0, 5.0, 5.0]), 10.0, 0.0, P, np.array([False, False, True]))
    assert a[0] == 0.0 and a[1] == 0.0 and a[2] < 0


def test_broadcast_over_vehicles_and_particles() -> None:
    rng = np.random.default_rng(0)
    theta = np.stack(
        [rng.uniform(5, 25, (3, 7)), rng.uniform(1, 4, (3, 7)), rng.uniform(0, 3, (3, 7)),
         rng.uniform(0.5, 2, (3, 7)), rng.uniform(0.5, 3, (3, 7)), rng.uniform(1, 4, (3, 7))],
        axis=-1,
    )
    v = np.array([[0.0], [8.0], [15.0]])
    gap = np.array([[3.0], [20.0], [50.0]])
    vl = np.array([[1.0], [9.0], [12.0]])
    a = idm_acceleration(v, gap, vl, IDMParams.from_array(theta))
    assert a.shape == (3, 7)
    for i in range(3):
        for j in (0, 6):
            one = idm_acceleration(v[i, 0], gap[i, 0], vl[i, 0], IDMParams.from_array(theta[i, j]))
            assert a[i, j] == pytest.approx(float(one), abs=1e-12)


def test_params_roundtrip_and_validation() -> None:
    arr = P.as_array()
    assert arr.shape == (6,)
    assert IDMParams.from_array(arr) == IDMParams(*arr)
    P.validate()
    for k, name in enumerate(PARAM_NAMES):
        bad = arr.copy()
        bad[k] = -1.0
        with pytest.raises(ValueError, match=name):
            IDMParams.from_array(bad).validate()
    with pytest.raises(ValueError, match="theta"):
        IDMParams.from_array(np.zeros(5))
    with pytest.raises(ValueError, match="min_gap"):
        idm_acceleration(1.0, 1.0, 1.0, P, min_gap=0.0)
    with pytest.raises(ValueError, match="max_decel"):
        idm_acceleration(1.0, 1.0, 1.0, P, max_decel=-1.0)


def test_speed_step_never_reverses() -> None:
    np.testing.assert_allclose(idm_speed_step([1.0, 5.0], [-50.0, 1.0], 0.1), [0.0, 5.1])


finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(
    v=st.floats(-5.0, 60.0),
    gap=st.floats(-50.0, 1e6),
    v_lead=st.floats(-5.0, 60.0),
    v0=st.floats(0.0, 60.0),
    s0=st.floats(0.0, 10.0),
    s1=st.floats(0.0, 10.0),
    T=st.floats(0.0, 4.0),
    a_max=st.floats(1e-9, 10.0),
    b=st.floats(1e-9, 10.0),
)
def test_finite_everywhere(
    v: float, gap: float, v_lead: float, v0: float, s0: float, s1: float, T: float,
    a_max: float, b: float,
) -> None:
    params = IDMParams(v0=v0, s0=s0, s1=s1, T=T, a_max=a_max, b=b)
    a = idm_acceleration(v, gap, v_lead, params)
    assert np.isfinite(a)
    assert a >= -MAX_DECEL
    assert a <= a_max + 1e-12  # never more than the maximum acceleration
    assert np.isfinite(idm_speed_step(v, a, 0.1)) and idm_speed_step(v, a, 0.1) >= 0
