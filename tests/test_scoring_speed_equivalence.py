"""OnlineScorer's batched evaluation against per-model scoring and a brute-force reference.

The scorer stacks the modes of every model issued at one step (and sharing a time grid) and
evaluates all pending predictions in one set of numpy calls. These tests check that this is
only an implementation detail: a model's numbers do not depend on which other models are
scored with it (bit for bit), and they match a direct per-agent computation of the documented
conventions (irregular steps, vanishing agents, padded rows, invalid modes, other grids).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp

from glk_env.metrics.online import OnlineScorer, interpolate_track
from glk_env.metrics.probabilistic import COV_FLOOR_M2, gaussian_nll
from glk_env.predictors.base import Prediction, Predictor, time_grid
from glk_env.scene import Scene

_EPS = 1e-6  # s, the scorer's tolerance on instants


class _RandomModes(Predictor):
    """Deterministic pseudo-random multi-modal predictions (a function of the scene only).

    `modes`: modes per prediction, drawn from this tuple at every call (so M may change from
    one issue to the next); `grid_dt` (s) overrides the requested dt (another time grid).
    Mode 0 is always valid; the others are invalid with probability 0.3 (zero mean/cov).
    """

    def __init__(self, seed: int, modes: tuple[int, ...] = (1,), grid_dt: float | None = None):
        self.seed, self.modes, self.grid_dt = seed, modes, grid_dt

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        rng = np.random.default_rng([self.seed, round(scene.time * 1000)])
        t = time_grid(horizon_s, self.grid_dt or dt)
        n, m = scene.num_agents, int(rng.choice(self.modes))
        vel = scene.velocity[:, None, None, :] + rng.normal(0.0, 1.0, (n, m, 1, 2))
        mean = np.zeros((n, m, t.size, 4))
        mean[..., :2] = scene.position[:, None, None, :] + t[None, None, :, None] * vel
        mean[..., 2:] = vel
        a = rng.normal(0.0, 0.5, (n, m, t.size, 4, 4)) * np.sqrt(t)[:, None, None]
        cov = a @ np.swapaxes(a, -1, -2)
        valid = np.ones((n, m), bool)
        valid[:, 1:] = rng.random((n, m - 1)) > 0.3
        mean[~valid], cov[~valid] = 0.0, 0.0
        prob = np.where(valid, rng.random((n, m)) + 0.1, 0.0)
        prob /= prob.sum(axis=1, keepdims=True)
        return Prediction(scene.ids, t, mean, cov, prob, valid, np.full((n, m), -1))


def _scenes(seed: int, steps: int = 30) -> list[Scene]:
    """Agents 0..7 moving at constant velocity plus noise; each step drops some agents (absent
    rows) and pads others (invalid rows); irregular steps, some off the 0.1 s grid."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-50.0, 50.0, (8, 2))
    vel = rng.normal(0.0, 8.0, (8, 2))
    t, out = 0.0, []
    for _ in range(steps):
        present = rng.random(8) > 0.1
        ids = np.flatnonzero(present)
        rng.shuffle(ids)
        valid = rng.random(ids.size) > 0.1
        noisy = pos[ids] + vel[ids] * t + rng.normal(0.0, 0.5, (ids.size, 2))
        out.append(Scene.create(noisy, vel[ids], ids=ids, valid=valid, time=t))
        t += float(rng.choice([0.3, 0.5, 1.0, 1.0, 1.25]))
    return out


def _models() -> dict[str, Predictor]:
    return {
        "uni": _RandomModes(1),
        "tri": _RandomModes(2, modes=(3,)),
        "varying": _RandomModes(3, modes=(1, 2, 4)),
        "coarse": _RandomModes(4, modes=(1, 2), grid_dt=0.25),  # a batch of its own
        "uni2": _RandomModes(5),
    }


def _run(models: dict[str, Predictor], scenes: list[Scene], **kw) -> tuple:
    scorer = OnlineScorer(models, horizon_s=3.0, dt=0.1, observe=False, **kw)
    reports = [scorer.step(scene) for scene in scenes]
    errors = {name: scorer.prediction_errors(name) for name in models}
    return reports, scorer.summary(), errors


@pytest.mark.parametrize(
    "kw",
    [
        {"horizons_s": (0.5, 1.0, 2.0, 3.0)},
        {"horizons_s": (1.0, 3.0), "every": 2, "points": "horizons"},
        {"horizons_s": tuple(np.arange(1, 13) * 0.25), "points": "horizons"},
    ],
)
def test_models_scored_together_match_scored_alone(kw):
    scenes = _scenes(0)
    together = _run(_models(), scenes, **kw)
    assert together[1]["tri"]["complete"] > 20 and together[1]["tri"]["incomplete"] > 10
    for name, model in _models().items():
        reports, summary, errors = _run({name: model}, scenes, **kw)
        assert [r[name] for r in together[0]] == [r[name] for r in reports]  # exact floats
        assert together[1][name] == summary[name]
        for key, value in errors[name].items():
            np.testing.assert_array_equal(together[2][name][key], value, err_msg=key)
            assert together[2][name][key].dtype == value.dtype


def _reference(model: Predictor, scenes: list[Scene], horizons: np.ndarray, points: str):
    """Per complete agent-prediction `(t_issue, id, ade, fde, nll, [Hr] horizon errors)`,
    straight from the conventions of `glk_env.metrics.online` (issue at every step)."""
    out = []
    for i, scene in enumerate(scenes):
        p = model.predict(scene, 3.0, 0.1)
        times = p.times[p.times <= 3.0 + _EPS]
        t_n = times.size
        for r in np.flatnonzero(scene.valid):
            ok = p.valid[r]
            logp = np.where(ok, np.log(np.maximum(p.prob[r], 1e-300)), -np.inf)
            start = np.broadcast_to(scene.position[r], (p.num_modes, 2))
            errs, nlls, taus, complete = [], [], [], False
            for later in scenes[i + 1 :]:
                tau = later.time - scene.time
                if tau > times[-1] + _EPS:  # the horizon passed between two steps
                    complete = bool(taus)
                    break
                hit = np.flatnonzero((later.ids == scene.ids[r]) & later.valid)
                if hit.size == 0:  # vanished
                    break
                x = later.position[hit[0]]
                mean = interpolate_track(times, start, p.mean[r, :, :t_n, :2], tau)  # [M, 2]
                cov = interpolate_track(times, np.zeros((p.num_modes, 4)),
                                        p.cov[r, :, :t_n, :2, :2].reshape(-1, t_n, 4), tau)
                errs.append(np.linalg.norm(x - mean, axis=1))
                nll_modes = gaussian_nll(mean, cov.reshape(-1, 2, 2), x, COV_FLOOR_M2)  # [M]
                nlls.append(-logsumexp(logp - nll_modes))
                taus.append(tau)
                if tau >= times[-1] - _EPS:
                    complete = True
                    break
            if not complete:
                continue
            e, taus_a = np.array(errs), np.array(taus)  # [P, M], [P]
            # index of the last evaluation point at or before each horizon (-1: none)
            last = np.searchsorted(taus_a, horizons + _EPS, side="right") - 1
            if points == "horizons" and np.any(last >= 0):
                ade_modes = e[last[last >= 0]].mean(axis=0)
                nll = float(np.mean(np.array(nlls)[last[last >= 0]]))
            else:
                ade_modes, nll = e.mean(axis=0), float(np.mean(nlls))
            best = int(np.argmin(np.where(ok, ade_modes, np.inf)))
            hz = np.where(last >= 0, e[np.maximum(last, 0), best], np.nan)
            out.append((scene.time, scene.ids[r], ade_modes[best], np.min(e[-1][ok]), nll, hz))
    return out


@pytest.mark.parametrize("points", ["steps", "horizons"])
def test_prediction_errors_match_brute_force_reference(points):
    scenes = _scenes(1)
    horizons = np.array([0.5, 1.0, 2.0, 3.0])
    _, summary, errors = _run(_models(), scenes, horizons_s=tuple(horizons), points=points)
    for name, model in _models().items():
        ref = _reference(model, scenes, horizons, points)
        got = errors[name]
        assert summary[name]["complete"] == len(ref) == got["ade"].size > 20
        order = np.lexsort((got["ids"], got["t_issue"]))  # the reference is in issue order
        ref_order = np.lexsort(([r[1] for r in ref], [r[0] for r in ref]))
        for j, key in enumerate(("t_issue", "ids", "ade", "fde", "nll", "horizon_errors")):
            want = np.array([ref[k][j] for k in ref_order])
            np.testing.assert_allclose(got[key][order], want, rtol=1e-12, atol=1e-12,
                                       err_msg=f"{name} {key}")
        assert summary[name]["ade"] == pytest.approx(np.mean(got["ade"]), rel=1e-12)
        assert summary[name]["nll"] == pytest.approx(np.mean(got["nll"]), rel=1e-12)


def _close(a, b) -> bool:
    """Equal reports: same keys, ints and Nones exact, floats to rounding (1e-12 relative)."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return bool(np.isclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True))
    return a == b


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**16), kw=st.sampled_from([
    {"horizons_s": (0.5, 1.0, 2.0, 3.0)},
    {"horizons_s": (1.0, 3.0), "every": 2, "points": "horizons"},
    {"horizons_s": (0.25, 3.0), "every": 3},
]))
def test_compiled_scorer_equals_numpy_reference(seed, kw):
    """The compiled steps (`advance_ring`, `score_slot`) against the readable numpy path, on
    scenes with vanishing and invalid agents, off-grid instants, varying modes, two grids."""
    scenes = _scenes(seed, steps=25)
    fast = _run(_models(), scenes, backend="numba", **kw)
    ref = _run(_models(), scenes, backend="numpy", **kw)
    assert ref[1]["tri"]["complete"] > 0
    assert _close(fast[0], ref[0]) and _close(fast[1], ref[1])
    for name in ref[2]:
        for key, value in ref[2][name].items():
            np.testing.assert_allclose(fast[2][name][key], value, rtol=1e-12, atol=1e-12,
                                       err_msg=f"{name} {key}")


class _BrokenMode(_RandomModes):
    """A valid mode with a NaN position from t = 1 s on (a broken model)."""

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        p = _RandomModes.predict(self, scene, horizon_s, dt)
        mean = p.mean.copy()
        mean[:, 0, 10:, 0] = np.nan
        return Prediction(p.ids, p.times, mean, p.cov, p.prob, p.valid, p.lane)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_a_non_finite_prediction_is_named_by_either_backend(backend):
    scorer = OnlineScorer({"broken": _BrokenMode(0)}, horizon_s=3.0, dt=0.1, observe=False,
                          backend=backend)
    with pytest.raises(ValueError, match="finite"):
        for scene in _scenes(2):
            scorer.step(scene)


def test_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="backend"):
        OnlineScorer({"uni": _RandomModes(1)}, horizon_s=3.0, backend="cuda")


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), g=st.integers(1, 4), n=st.integers(1, 300),
       hr=st.integers(1, 12))
def test_totals_of_all_models_at_once_equal_model_by_model(seed, g, n, hr):
    """`_add_models` (the compiled path's totals) against `_Totals.add` of each model's
    `RowScores`, bit for bit: sums, miss counts, horizon sums and counts, parts."""
    from glk_env.metrics.displacement import miss_indicator
    from glk_env.metrics.online import _add_models, _Totals
    from glk_env.metrics.online_scores import RowScores

    rng = np.random.default_rng(seed)
    res = rng.lognormal(0.0, 1.0, (g, 3, n)) * 10.0 ** rng.uniform(-3, 3, (g, 3, n))
    hz = rng.lognormal(0.0, 1.0, (g, n, hr))
    hz[rng.random(hz.shape) < 0.3] = np.nan
    ids = rng.integers(0, 1000, n)
    at_once = [_Totals(hr) for _ in range(g)]
    one_by_one = [_Totals(hr) for _ in range(g)]
    for t_issue in (0.5, 1.5):  # two issues: the sums accumulate
        _add_models(at_once, t_issue, ids, res, hz, 2.0)
        for j, tot in enumerate(one_by_one):
            s = RowScores(ade=res[j, 0].copy(), fde=res[j, 1].copy(), nll=res[j, 2].copy(),
                          miss=miss_indicator(res[j, 1], 2.0), horizon_errors=hz[j].copy())
            tot.add(t_issue, ids, s, 2.0)
    for a, b in zip(at_once, one_by_one, strict=True):
        assert (a.complete, a.ade_sum, a.fde_sum, a.nll_sum, a.misses) == (
            b.complete, b.ade_sum, b.fde_sum, b.nll_sum, b.misses)
        assert a.hz_sum.tobytes() == b.hz_sum.tobytes()
        assert a.hz_count.tobytes() == b.hz_count.tobytes()
        for pa, pb in zip(a.parts, b.parts, strict=True):
            for x, y in zip(pa, pb, strict=True):
                np.testing.assert_array_equal(x, y)


class _Reordered(_RandomModes):
    """Predictions whose rows are the scene's agents in reverse order (or as int32 ids)."""

    def __init__(self, seed: int, reverse: bool):
        super().__init__(seed)
        self.reverse = reverse

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        p = _RandomModes.predict(self, scene, horizon_s, dt)
        ids = p.ids[::-1].copy() if self.reverse else p.ids.astype(np.int32)
        return Prediction(ids, p.times, p.mean, p.cov, p.prob, p.valid, p.lane)


def test_prediction_rows_must_follow_the_scene_order():
    scenes = _scenes(2, steps=3)
    with pytest.raises(ValueError, match="agent order"):
        _run({"rev": _Reordered(1, reverse=True)}, scenes)
    # the same ids in another integer dtype follow the order
    assert _run({"i32": _Reordered(1, reverse=False)}, scenes)[1]["i32"]["incomplete"] >= 0
