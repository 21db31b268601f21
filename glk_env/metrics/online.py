"""Online scoring of trajectory predictions against the positions that arrive later.

`OnlineScorer` is pure (no highway-env import): it is fed one `Scene` per step, in time order.
At every `every`-th step each model predicts every valid agent of the scene; the prediction is
stored (issue time, agent ids, time grid, mean positions, position covariance) until its horizon
has passed. At each later step, every stored prediction whose horizon has not passed gets one
more evaluation point: its mean and covariance at the now-observed instant and the true
position. When the horizon is reached the numbers come from the `glk_env.metrics` functions
(the same ones glk-bench uses), applied to what arrived.

Conventions (documented choices):
- Evaluation points: the observation instants `t` with `0 < t - t_issue <= horizon` (those are
  the env steps). The prediction's time grid need not fall on them: the predicted mean position
  and position covariance are interpolated linearly in time to `t - t_issue`, with the
  agent's position at issue as the value at offset 0.
- An agent-prediction is *complete* when the agent was observed at every step up to the step
  that reaches (or first passes) the horizon, and has at least one evaluation point. An agent
  that vanishes (absent from the scene or not valid) before that is *incomplete*; so is every
  prediction still pending when the episode ends (`summary`). Only complete predictions enter
  ADE, FDE, miss rate, NLL and the per-horizon errors, so nothing is averaged over a partial
  horizon, and the incomplete count says how much was left out.
- ADE = mean displacement over the evaluation points; FDE = displacement at the last one
  (`ade_from_errors`, `fde_from_errors`). Multi-modal predictions: minADE and minFDE over valid
  modes (each minimised on its own, `masked_min`), the per-horizon errors of the minADE mode
  (`best_mode`), and the NLL of the mixture (`mixture_nll_per_step`, mode probabilities `prob`
  renormalised over the valid modes). A miss is minFDE > `miss_threshold_m` (`miss_indicator`).
- NLL: `-log N(x_true; mu, S + nll_min_var I)` of the 2-D position, averaged over evaluation
  points. `nll_min_var` (m^2) keeps deterministic models (zero covariance) finite.
- Per-horizon error for a reporting horizon `h`: the displacement at the last evaluation point
  at or just before `h` (not counted when no evaluation point precedes `h`).
- `points="horizons"` (option): ADE and NLL average over the reporting horizons instead of
  every evaluation point (each horizon taking the last evaluation point at or before it, as
  above), so a 0.5 s `horizons_s` grid gives glk-bench's 12-point ADE (`docs/consistency.md`).
  FDE, completeness and the choice of the minADE mode are as above.
- `prediction_errors(name)`: the per-prediction numbers of the complete agent-predictions
  of the episode so far (issue time, agent id, ADE, FDE, NLL, per-horizon errors), e.g. for
  sorted-error plots; kept until `reset`.

Implementation: pending predictions live in `glk_env.metrics.pending` (one ring per time
grid, normally one: every model predicts on the scorer's dt). A step looks up and records the
truth of every pending prediction of every model with a fixed number of numpy calls; a
prediction is interpolated to its evaluation instants and scored (one compiled call,
`glk_env.metrics.online_scores`) when its horizon is reached. Each row (agent, model) is
scored on its own, so a model's numbers are bit for bit those it gets when scored alone
(`tests/test_scoring_speed_equivalence.py`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from glk_env.geometry.map_index import MapIndex
from glk_env.metrics.online_scores import RowScores, score_points, score_rows
from glk_env.metrics.pending import EPS_T, PendingRing
from glk_env.metrics.pending_kernels import advance_ring, score_slot, score_slots
from glk_env.metrics.probabilistic import COV_FLOOR_M2
from glk_env.predictors.base import Prediction, Predictor
from glk_env.predictors.joint import predict_together
from glk_env.scene import Scene

__all__ = ["OnlineScorer", "interpolate_track"]

_PER_PREDICTION = ("t_issue", "ids", "ade", "fde", "nll", "horizon_errors")
_POINTS = ("steps", "horizons")
_BACKENDS = ("numba", "numpy")


def interpolate_track(
    times: np.ndarray, start: np.ndarray, values: np.ndarray, t: float
) -> np.ndarray:
    """Linear interpolation of a track at offset `t` (s), batched over leading axes.

    Args:
        times: `[T]` s, increasing, > 0 (the prediction grid).
        start: `[..., D]` value at offset 0 (e.g. the position at issue).
        values: `[..., T, D]` values on `times`.
        t: offset, s, clipped to `[0, times[-1]]`.

    Returns:
        `[..., D]` interpolated values.
    """
    t = float(np.clip(t, 0.0, times[-1]))
    k = int(np.searchsorted(times, t - EPS_T))  # first grid point >= t
    t1 = times[k]
    v1 = values[..., k, :]
    if abs(t1 - t) <= EPS_T:
        return v1
    t0, v0 = (0.0, start) if k == 0 else (times[k - 1], values[..., k - 1, :])
    w = (t - t0) / (t1 - t0)
    return (1.0 - w) * v0 + w * v1


@dataclass
class _Totals:
    """Episode accumulators of one model."""

    n_hz: int
    complete: int = 0
    incomplete: int = 0
    ade_sum: float = 0.0
    fde_sum: float = 0.0
    nll_sum: float = 0.0
    misses: int = 0
    pending: int = 0  # agent-predictions waiting for their horizon
    hz_sum: np.ndarray = field(default_factory=lambda: np.zeros(0))
    hz_count: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    # per finalised issue, the arrays of `_PER_PREDICTION` of its complete agent-predictions
    # (`[n]` each, `[n, Hr]` for the horizon errors; see `prediction_errors`)
    parts: list[tuple[np.ndarray, ...]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.hz_sum = np.zeros(self.n_hz)
        self.hz_count = np.zeros(self.n_hz, dtype=np.int64)

    def add(self, t_issue: float, ids: np.ndarray, s: RowScores, threshold_m: float) -> None:
        """Add the complete agent-predictions `ids [n]` of one issue, scored `s` (`[n]`
        each, `[n, Hr]` horizon errors; contiguous, so the sums do not depend on the other
        models scored with this one)."""
        n = ids.shape[0]
        ok = np.isfinite(s.horizon_errors)
        self.complete += n
        self.ade_sum += float(s.ade.sum())
        self.fde_sum += float(s.fde.sum())
        self.nll_sum += float(s.nll.sum())
        self.misses += int(np.count_nonzero(s.miss == 1.0))
        self.hz_sum += np.where(ok, s.horizon_errors, 0.0).sum(axis=0)
        self.hz_count += ok.sum(axis=0)
        self.parts.append((np.full(n, t_issue), ids, s.ade, s.fde, s.nll, s.horizon_errors))


def _add_models(tots: Sequence[_Totals], t_issue: float, ids: np.ndarray, res: np.ndarray,
                hz: np.ndarray, threshold_m: float) -> None:
    """`_Totals.add` of G models at once, with the same numbers bit for bit: `res [G, 3, n]`
    (ADE, FDE, NLL rows) and `hz [G, n, Hr]` of the complete agents `ids [n]` of one issue.

    Each sum runs over one model's own n values in the same order as `add`'s (a contiguous
    last axis is summed pairwise, as a 1-D array is; the horizon errors are added row after
    row, as `sum(axis=0)` of `[n, Hr]` does), and a miss is FDE > threshold_m, which is
    `miss_indicator(FDE) == 1.0`: `tests/test_scoring_speed_equivalence.py`."""
    n = ids.shape[0]
    sums = res.sum(axis=2).tolist()  # [G][3]
    misses = np.count_nonzero(res[:, 1] > threshold_m, axis=1).tolist()  # [G]
    ok = np.isfinite(hz)
    hz_sum = np.where(ok, hz, 0.0).sum(axis=1)  # [G, Hr]
    hz_count = ok.sum(axis=1)  # [G, Hr]
    t = np.full(n, t_issue)  # shared: `parts` are only read
    for j, tot in enumerate(tots):
        tot.complete += n
        ade, fde, nll = sums[j]
        tot.ade_sum += ade
        tot.fde_sum += fde
        tot.nll_sum += nll
        tot.misses += misses[j]
        tot.hz_sum += hz_sum[j]
        tot.hz_count += hz_count[j]
        tot.parts.append((t, ids, res[j, 0], res[j, 1], res[j, 2], hz[j]))


class OnlineScorer:
    """Scores several predictors online, one scene at a time.

    Args:
        predictors: model name -> predictor instance, or a sequence of registry names
            (instantiated with `glk_env.predictors.make`).
        horizon_s: prediction horizon, s (> 0).
        dt: the models' time step, s (0 < dt <= horizon_s; horizon a multiple of dt).
        horizons_s: reporting horizons for the per-horizon errors, s (sorted, unique, in
            `(0, horizon_s]`); default `(horizon_s,)`.
        every: issue predictions every `every`-th scene (>= 1).
        miss_threshold_m: an FDE above this is a miss, m (> 0).
        nll_min_var: variance added to the predicted position covariance for the NLL, m^2 (> 0).
        observe: call `observe(scene)` of every predictor in `step` (set False when the caller
            feeds stateful predictors itself, as `PredictionWrapper` does).
        points: "steps" (default): ADE and NLL average over every evaluation point;
            "horizons": over the reporting horizons `horizons_s` only (glk-bench's ADE with a
            `step_s` grid of horizons; see the module docstring).
        backend: "numba" (default): each step records and scores in two compiled calls
            (`glk_env.metrics.pending_kernels`); "numpy": the readable reference
            (`PendingRing.record`, `tracks_at`, `score_rows(backend="numpy")`), for
            debugging. The two agree to rounding (`tests/test_scoring_backends.py`).

    Raises:
        ValueError: naming the bad argument.
    """

    def __init__(
        self,
        predictors: Mapping[str, Predictor] | Sequence[str],
        horizon_s: float,
        dt: float = 0.1,
        horizons_s: Sequence[float] | None = None,
        every: int = 1,
        miss_threshold_m: float = 2.0,
        nll_min_var: float = COV_FLOOR_M2,
        observe: bool = True,
        points: str = "steps",
        backend: str = "numba",
    ) -> None:
        self.predictors: dict[str, Predictor] = _models(predictors)
        if not (np.isfinite(horizon_s) and horizon_s > 0):
            raise ValueError(f"horizon_s must be > 0, got {horizon_s!r}")
        if not (np.isfinite(dt) and 0 < dt <= horizon_s):
            raise ValueError(f"dt must be in (0, horizon_s={horizon_s}], got {dt!r}")
        hz = np.asarray((horizon_s,) if horizons_s is None else tuple(horizons_s), dtype=float)
        if hz.ndim != 1 or hz.size == 0 or np.any(hz <= 0) or np.any(hz > horizon_s + EPS_T):
            raise ValueError(
                f"horizons_s must lie in (0, horizon_s={horizon_s}], got {hz.tolist()}"
            )
        if np.any(np.diff(hz) <= 0):
            raise ValueError(f"horizons_s must be sorted and unique, got {hz.tolist()}")
        if int(every) != every or every < 1:
            raise ValueError(f"every must be an integer >= 1, got {every!r}")
        if not (miss_threshold_m > 0):
            raise ValueError(f"miss_threshold_m must be > 0, got {miss_threshold_m!r}")
        if not (nll_min_var > 0):
            raise ValueError(f"nll_min_var must be > 0, got {nll_min_var!r}")
        if points not in _POINTS:
            raise ValueError(f"points must be one of {_POINTS}, got {points!r}")
        if backend not in _BACKENDS:
            raise ValueError(f"backend must be one of {_BACKENDS}, got {backend!r}")
        self.backend = backend
        self.horizon_s = float(horizon_s)
        self.dt = float(dt)
        self.horizons_s = hz
        self.every = int(every)
        self.miss_threshold_m = float(miss_threshold_m)
        self.nll_min_var = float(nll_min_var)
        self.observe = bool(observe)
        self.points = points
        # one ring per (time grid, models on it); kept across episodes (capacity only)
        self._rings: dict[tuple[tuple[float, ...], tuple[str, ...]], PendingRing] = {}
        self._totals: dict[str, _Totals] = {}
        self._steps = 0
        self._issued = 0  # issue counter: finalisation in issue order
        self._index: MapIndex | None = None  # of the last scene's lane map
        # a prediction grid's (dtype, bytes) -> (t_keep, kept grid) (`_grid_of`)
        self._grids: dict[tuple[str, bytes], tuple[int, tuple[float, ...]]] = {}
        self._horizons = tuple(float(h) for h in hz)  # `running()`'s horizons_s
        self.reset()

    @property
    def models(self) -> list[str]:
        return list(self.predictors)

    @property
    def issues_next(self) -> bool:
        """Whether the next `step` issues new predictions."""
        return self._steps % self.every == 0

    def reset(self) -> None:
        """Forget stored predictions and totals (a new episode). Predictors are not reset."""
        for ring in self._rings.values():
            ring.clear()
        self._totals = {name: _Totals(self.horizons_s.size) for name in self.predictors}
        self._steps = 0

    # --------------------------------------------------------------------------------------
    def step(
        self, scene: Scene, predictions: Mapping[str, Prediction] | None = None
    ) -> dict[str, dict[str, Any]]:
        """Evaluate stored predictions against `scene`, then issue new ones.

        Args:
            scene: the scene observed now (its `time` in s must increase from call to call).
            predictions: optional model name -> prediction made on this very scene with a
                horizon >= `horizon_s` (longer ones are cut); computed here when missing.

        Returns:
            `running()`.
        """
        self._evaluate(scene)
        if self.observe:
            for pred in {id(p): p for p in self.predictors.values()}.values():
                pred.observe(scene)
        if self._steps % self.every == 0:
            self._issue(scene, predictions)
        self._steps += 1
        return self.running()

    def _predictions(self, scene: Scene, predictions: Mapping[str, Prediction] | None
                     ) -> dict[str, Prediction]:
        """Every model's prediction on `scene`: the given ones, the missing ones made in one
        joint call (models of equal plan parameters share their plan)."""
        given = dict(predictions or {})
        missing = [name for name in self.predictors if given.get(name) is None]
        if missing:
            if scene.lanes is not None:
                self._index = MapIndex.reuse(self._index, scene.lanes)
            made = predict_together([self.predictors[name] for name in missing], scene,
                                    self.horizon_s, self.dt, index=self._index)
            given.update(zip(missing, made, strict=True))
        return given

    def _issue(self, scene: Scene, predictions: Mapping[str, Prediction] | None) -> None:
        """Store the predictions of every model made on `scene`, one slot per time grid."""
        given = self._predictions(scene, predictions)
        grids: dict[tuple[float, ...], list[tuple[str, Prediction, int]]] = {}
        scene_ids = scene.ids.tobytes()  # equal integer arrays of one dtype: equal bytes
        for name in self.predictors:
            p = given[name]
            t_keep, grid = self._grid_of(name, p.times)
            # rows of the prediction are the scene's agents, in the scene's order
            if p.ids is not scene.ids and not (
                p.ids.dtype == scene.ids.dtype and p.ids.shape == scene.ids.shape
                and p.ids.tobytes() == scene_ids
            ) and (p.ids.shape[0] != scene.num_agents or not np.array_equal(p.ids, scene.ids)):
                raise ValueError(
                    f"prediction of {name!r} does not follow the scene's agent order"
                )
            grids.setdefault(grid, []).append((name, p, t_keep))
        rows = scene.valid  # [N0] bool
        ids = scene.ids[rows]
        n = ids.shape[0]
        if n == 0:
            return
        sel: np.ndarray | slice = slice(None) if n == scene.num_agents else np.flatnonzero(rows)
        start = scene.position[rows]
        for times, members in grids.items():
            names = tuple(name for name, _, _ in members)
            ring = self._rings.get((times, names))
            if ring is None:
                ring = self._rings[(times, names)] = PendingRing(np.array(times), names)
            tracks = [(p.mean, p.cov, p.prob, p.valid) for _, p, _ in members]
            ring.store(self._issued, scene.time, ids, start, tracks, sel)
            self._issued += 1
            for name in names:
                self._totals[name].pending += n

    def _grid_of(self, name: str, times: np.ndarray) -> tuple[int, tuple[float, ...]]:
        """`(t_keep, grid)`: the prefix of a prediction's `times [T]` s up to `horizon_s`
        (its length and values); ValueError when it falls short of the horizon. Every model
        predicts on the same few grids step after step: the answers are kept per grid (a
        handful; the memo is cleared when it grows past 16)."""
        raw = (times.dtype.str, times.tobytes())
        hit = self._grids.get(raw)
        if hit is not None:
            return hit
        t_keep = int(np.count_nonzero(times <= self.horizon_s + EPS_T))  # a prefix
        if t_keep == 0 or times[t_keep - 1] < self.horizon_s - EPS_T:
            raise ValueError(
                f"prediction of {name!r} reaches {times[-1] if times.size else 0} s, "
                f"the scorer needs horizon_s={self.horizon_s}"
            )
        if len(self._grids) >= 16:
            self._grids.clear()
        hit = self._grids[raw] = (t_keep, tuple(times[:t_keep].tolist()))
        return hit

    def _evaluate(self, scene: Scene) -> None:
        """Add an evaluation point (the instant of `scene`) to every stored prediction whose
        horizon has not passed, and finalise those whose horizon is reached (or passed), in
        issue order."""
        close: list[tuple[int, PendingRing, int]] = []  # (issue number, ring, slot)
        if self.backend == "numba":
            order = np.argsort(scene.ids, kind="stable")
            sorted_ids = scene.ids[order]  # a fresh contiguous copy
            if sorted_ids.dtype != np.int64:
                sorted_ids = sorted_ids.astype(np.int64)
            for ring in self._rings.values():
                ring.room_for_a_point()
                done = advance_ring(
                    ring.seq, ring.t_issue, ring.rows, ring.horizon, float(scene.time), EPS_T,
                    ring.ids, ring.alive, ring.pts_truth, ring.pts_tau, ring.points,
                    sorted_ids, order, scene.valid, scene.position)
                close += [(int(ring.seq[k]), ring, int(k)) for k in done]
        else:
            close = self._advance_reference(scene)
        for _, ring, k in sorted(close, key=lambda c: c[0]):
            self._finalize(ring, k)
            ring.free(k)

    def _advance_reference(self, scene: Scene) -> list[tuple[int, PendingRing, int]]:
        """`advance_ring`'s reference: record the truth of the due slots, list the done ones."""
        now = scene.time
        lookup = _IdLookup(scene)
        close: list[tuple[int, PendingRing, int]] = []
        for ring in self._rings.values():
            live = np.flatnonzero(ring.seq >= 0)
            if live.size == 0:
                continue
            tau = now - ring.t_issue[live]
            h = ring.horizon
            due = (tau > EPS_T) & (tau <= h + EPS_T)
            # the horizon reached now, or passed between two steps
            done = (tau > h + EPS_T) | (due & (tau >= h - EPS_T))
            if due.any():
                slots = live[due]
                truth, found = lookup(ring.ids[slots])
                ring.record(slots, tau[due], truth, found)
            close += [(int(ring.seq[k]), ring, int(k)) for k in live[done]]
        return close

    def _finalize(self, ring: PendingRing, k: int) -> None:
        """Add the slot's complete agent-predictions to the totals of its models."""
        n, p = int(ring.rows[k]), int(ring.points[k])
        tots = [self._totals[name] for name in ring.names]
        done = ring.alive[k, :n] if p else np.zeros(n, dtype=bool)
        nd = int(np.count_nonzero(done))
        for tot in tots:
            tot.pending -= n
            tot.incomplete += n - nd
        if nd == 0:
            return
        rows: np.ndarray | slice = slice(None) if nd == n else done
        ids = ring.ids[k, :n][rows].copy()  # kept in `parts`; the slot will be reused
        t_issue = float(ring.t_issue[k])
        compiled = self._scores_compiled(ring, k, done) if self.backend == "numba" else None
        if compiled is not None:
            _add_models(tots, t_issue, ids, *compiled, self.miss_threshold_m)
            return
        # the reference (and its ValueError naming a bad value)
        scores = self._scores_reference(ring, k, rows, nd)
        g = len(ring.names)
        for j, tot in enumerate(tots):
            tot.add(t_issue, ids, _model_rows(scores, j, g), self.miss_threshold_m)

    def _scores_compiled(self, ring: PendingRing, k: int, done: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray] | None:
        """`(res [G, 3, R], hz [G, R, Hr])`: each model's ADE, FDE, NLL and horizon errors
        of slot k's complete agents `done [N]` (`score_slot`), or None when a value is not
        finite (the reference then names it)."""
        slot = ring.slots[k]
        assert slot is not None
        cols = np.flatnonzero(done)
        src = cols if isinstance(slot.sel, slice) else slot.sel[cols]
        taus = ring.pts_tau[k, :int(ring.points[k])]
        at, last = score_points(taus, self.horizons_s, self.points)
        g = len(slot.tracks)
        res, hz = np.empty((g, 3, cols.size)), np.empty((g, cols.size, self.horizons_s.size))
        truth = ring.pts_truth[k]
        args = (src, cols, slot.start, truth, ring.times, taus, EPS_T, at, last,
                self.nll_min_var)
        if g > 1 and _one_type(slot.tracks):  # one compiled call for the G models
            mus, sigs, prs, oks = (tuple(part) for part in zip(*slot.tracks, strict=True))
            return None if score_slots(mus, sigs, prs, oks, *args, res, hz) >= 0 else (res, hz)
        for j, (mu, sig, pr, ok) in enumerate(slot.tracks):
            if score_slot(mu, sig, pr, ok, *args, res[j], hz[j]) >= 0:
                return None
        return res, hz

    def _scores_reference(self, ring: PendingRing, k: int, rows: np.ndarray | slice,
                          nd: int) -> RowScores:
        """The scores of slot k's agents `rows` for every model of the ring, rows agent-major
        (agent i, model j is row i G + j), from `tracks_at` and `score_rows`."""
        p, g = int(ring.points[k]), len(ring.names)
        mean, cov, prob, valid = ring.tracks_at(k, rows)  # [nd, G, M, P, ...]
        m = prob.shape[2]
        return score_rows(
            pred=mean.reshape(nd * g, m, p, 2),
            cov=cov.reshape(nd * g, m, p, 2, 2),
            truth=np.repeat(ring.pts_truth[k, :p, :int(ring.rows[k])].transpose(1, 0, 2)[rows],
                            g, axis=0),
            prob=prob.reshape(nd * g, m),
            mode_valid=valid.reshape(nd * g, m),
            taus=ring.pts_tau[k, :p],
            horizons_s=self.horizons_s,
            points=self.points,
            floor_m2=self.nll_min_var,
            threshold_m=self.miss_threshold_m,
            backend="numpy" if self.backend == "numpy" else "numba",
        )

    # --------------------------------------------------------------------------------------
    def running(self) -> dict[str, dict[str, Any]]:
        """Per model, over the episode so far: `ade`, `fde` (m), `horizon_errors` (tuple, m,
        one per `horizons_s`), `horizons_s`, `complete`, `incomplete`, `pending`
        (agent-predictions still waiting for their horizon). Undefined values are None
        rather than NaN: `ade` and `fde` stay None until a first prediction is complete (its
        horizon has passed, `horizon_s` after the first issue), a per-horizon error until an
        evaluation point reaches that horizon. None rather than NaN, so that equal reports
        compare equal (gymnasium's determinism checks compare infos)."""
        out: dict[str, dict[str, Any]] = {}
        horizons = self._horizons
        for name, tot in self._totals.items():
            c = tot.complete
            hz = tuple(
                float(s / k) if k else None
                for s, k in zip(tot.hz_sum.tolist(), tot.hz_count.tolist(), strict=True)
            )
            out[name] = {
                "ade": tot.ade_sum / c if c else None,
                "fde": tot.fde_sum / c if c else None,
                "horizon_errors": hz,
                "horizons_s": horizons,
                "complete": c,
                "incomplete": tot.incomplete,
                "pending": tot.pending,
            }
        return out

    def prediction_errors(self, name: str) -> dict[str, np.ndarray]:
        """Per-prediction numbers of model `name` over the complete agent-predictions of the
        episode so far (in completion order; kept after `summary`, cleared by `reset`).

        Returns (P complete agent-predictions, Hr = `horizons_s.size`):
            `{"t_issue": [P] s, "ids": [P] int64 agent id, "ade": [P] m, "fde": [P] m,
            "nll": [P] nats, "horizon_errors": [P, Hr] m (NaN where no evaluation point
            precedes the horizon)}`, the same numbers `running()` / `summary()` average.

        Raises:
            ValueError: naming the unknown model and listing the scored ones.
        """
        if name not in self._totals:
            raise ValueError(f"unknown model {name!r}; scored models: {self.models}")
        parts = self._totals[name].parts
        if parts:
            columns = zip(*parts, strict=True)
            out = {key: np.concatenate(c) for key, c in zip(_PER_PREDICTION, columns, strict=True)}
        else:
            out = {key: np.zeros(0) for key in _PER_PREDICTION}
            out["horizon_errors"] = np.zeros((0, self.horizons_s.size))
        out["ids"] = out["ids"].astype(np.int64)
        return out

    def summary(self) -> dict[str, dict[str, Any]]:
        """Close the episode: pending predictions become incomplete. Per model: `ade`, `fde`
        (m), `miss_rate` (fraction of complete predictions with FDE > `miss_threshold_m`),
        `nll` (mean Gaussian NLL of the true positions, nats), `horizon_errors`, `complete`,
        `incomplete`. Values are None when nothing was complete."""
        for ring in self._rings.values():
            ring.clear()
        for tot in self._totals.values():
            tot.incomplete += tot.pending
            tot.pending = 0
        out = self.running()
        for name, tot in self._totals.items():
            c = tot.complete
            entry = out[name]
            entry.pop("pending")
            entry["miss_rate"] = tot.misses / c if c else None
            entry["nll"] = tot.nll_sum / c if c else None
        return out


def _models(predictors: Mapping[str, Predictor] | Sequence[str]) -> dict[str, Predictor]:
    """Name -> predictor, instantiating registry names; ValueError on duplicates / none."""
    if isinstance(predictors, Mapping):
        models = dict(predictors)
    else:
        from glk_env.predictors import make

        names = list(predictors)
        if len(set(names)) != len(names):
            raise ValueError(f"predictors: duplicated names in {names}")
        models = {name: make(name) for name in names}
    if not models:
        raise ValueError("predictors: need at least one model")
    return models


def _one_type(tracks: Sequence[tuple[np.ndarray, ...]]) -> bool:
    """Whether the G tracks' means, covariances, probabilities and validities are each of one
    array type (dtype, dimensions, C order): tuples numba can index (`score_slots`)."""
    first = tracks[0]
    return all(
        a.dtype == b.dtype and a.ndim == b.ndim and a.flags.c_contiguous and b.flags.c_contiguous
        and a.flags.aligned and b.flags.aligned and a.flags.writeable == b.flags.writeable
        for track in tracks[1:] for a, b in zip(first, track, strict=True)
    )


def _model_rows(s: RowScores, j: int, g: int) -> RowScores:
    """The rows of model `j` of `g` (rows are agent-major: agent i, model j is row i g + j),
    as contiguous arrays."""
    if g == 1:
        return s
    pick = slice(j, None, g)
    return RowScores(*(np.ascontiguousarray(x[pick]) for x in
                       (s.ade, s.fde, s.nll, s.miss, s.horizon_errors)))


class _IdLookup:
    """Where agents are in a scene: `lookup(ids [...]) -> (position [..., 2] m, found [...])`,
    found = present and valid (one sort of the scene's ids per step)."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.order = np.argsort(scene.ids, kind="stable")
        self.sorted_ids = scene.ids[self.order]

    def __call__(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.sorted_ids.size == 0:
            return np.zeros((*ids.shape, 2)), np.zeros(ids.shape, dtype=bool)
        # searchsorted gives 0 .. size: clip the top (np.minimum, as np.clip is slower)
        k = np.minimum(np.searchsorted(self.sorted_ids, ids), self.sorted_ids.size - 1)
        row = self.order[k]
        found = (self.sorted_ids[k] == ids) & self.scene.valid[row]
        return self.scene.position[row], found
