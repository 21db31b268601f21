"""Online scoring of trajectory predictions against the positions that arrive later.

`OnlineScorer` is pure (no highway-env import): it is fed one `Scene` per step, in time order.
At every `every`-th step each model predicts every valid agent of the scene; the prediction is
stored (issue time, agent ids, time grid, mean positions, position covariance) until its horizon
has passed. At each later step, every stored prediction whose horizon has not passed is evaluated
against the now-observed positions.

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
- ADE = mean displacement over the evaluation points; FDE = displacement at the last one.
  Multi-modal predictions: minADE and minFDE over valid modes (each minimised on its own), the
  per-horizon errors of the minADE mode, and the NLL of the mixture (mode probabilities `prob`).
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

Implementation: the predictions issued at one step by the models that share a time grid are
stored together, their modes side by side, and a step evaluates every pending prediction of
every model with one set of numpy calls (one id lookup, one NLL call), since at ~10 agents
the cost is the number of numpy calls. A model's numbers are bit for bit those it gets when
scored alone (`tests/test_scoring_speed_equivalence.py`).
"""

from __future__ import annotations

from bisect import bisect_left
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import logsumexp

from glk_env.geometry.map_index import MapIndex
from glk_env.metrics.probabilistic import COV_FLOOR_M2, gaussian_nll
from glk_env.predictors.base import Prediction, Predictor
from glk_env.predictors.joint import predict_together
from glk_env.scene import Scene

__all__ = ["OnlineScorer", "interpolate_track"]

_EPS_T = 1e-6  # s, tolerance when comparing instants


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
    k = int(np.searchsorted(times, t - _EPS_T))  # first grid point >= t
    t1 = times[k]
    v1 = values[..., k, :]
    if abs(t1 - t) <= _EPS_T:
        return v1
    t0, v0 = (0.0, start) if k == 0 else (times[k - 1], values[..., k - 1, :])
    w = (t - t0) / (t1 - t0)
    return (1.0 - w) * v0 + w * v1


@dataclass(frozen=True)
class _Columns:
    """Where the G models of a batch sit on its stacked mode axis of S columns (cached per
    tuple of mode counts)."""

    start: np.ndarray  # [G] int, first column of each model
    model: np.ndarray  # [S] int, the model (0 .. G-1) of each column
    uni: tuple[np.ndarray, np.ndarray]  # ([U] model, [U] its column) of the models with M = 1
    multi: tuple[tuple[int, int, int], ...]  # (model, first column, end column) when M != 1

    @staticmethod
    def of(modes: tuple[int, ...]) -> _Columns:
        """The columns of models with `modes` [G] modes each."""
        start = np.cumsum((0, *modes[:-1]))
        one = [g for g, m in enumerate(modes) if m == 1]
        return _Columns(
            start=start,
            model=np.repeat(np.arange(len(modes)), modes),
            uni=(np.array(one, dtype=np.intp), start[one]),
            multi=tuple((g, int(start[g]), int(start[g]) + m)
                        for g, m in enumerate(modes) if m != 1),
        )


@dataclass(eq=False)
class _Batch:
    """The predictions issued at one step by the models that share one time grid, waiting for
    their truth: N agents (the scene's valid ones at issue), G models.

    The modes of the G models are stacked along one mode axis of S = M_1 + ... + M_G columns
    (model g owns columns `cols.start[g]` to `cols.start[g] + M_g`), so that one set of numpy
    calls evaluates every model at once: per step the cost is in the number of numpy calls,
    not in the array sizes (N ~ 10). Every number is still computed per model exactly as it
    would be alone (elementwise, or reduced over that model's own columns / agents).
    """

    t_issue: float  # s
    names: tuple[str, ...]  # [G] scored models, in the scorer's order
    ids: np.ndarray  # [N] int64
    times: list[float]  # [T] s after t_issue, as Python floats (bisect, scalar weights)
    start: np.ndarray  # [N, 2] m, position at issue (the value at offset 0)
    # the predictions' own arrays, not copied (predictions are never mutated); a step reads
    # one or two grid points of them (`_at`), so stacking the models' whole tracks at issue
    # would copy far more than it saves
    means: tuple[np.ndarray, ...]  # [G] of [N0, M_g, T0 >= T, 4] m, m/s
    covs: tuple[np.ndarray, ...]  # [G] of [N0, M_g, T0, 4, 4]
    sel: np.ndarray | None  # [N] rows of means/covs of the stored agents; None = all
    logp: np.ndarray  # [N, S] log mode probabilities (-inf for invalid modes)
    cols: _Columns
    alive: np.ndarray  # [N] bool, observed at every step so far
    err_sum: np.ndarray  # [N, S] m
    err_last: np.ndarray  # [N, S] m
    nll_sum: np.ndarray  # [N, G]
    hz_err: np.ndarray  # [N, S, Hr] m, NaN until an evaluation point reaches the horizon
    hz_nll: np.ndarray  # [N, G, Hr] (points="horizons")
    points: int = 0

    @property
    def horizon(self) -> float:
        """s, the last instant of the time grid."""
        return self.times[-1]


_PER_PREDICTION = ("t_issue", "ids", "ade", "fde", "nll", "horizon_errors")
_POINTS = ("steps", "horizons")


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
    hz_sum: np.ndarray = field(default_factory=lambda: np.zeros(0))
    hz_count: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    # per finalised batch, the arrays of `_PER_PREDICTION` of its complete agent-predictions
    # (`[n]` each, `[n, Hr]` for the horizon errors; see `prediction_errors`)
    parts: list[tuple[np.ndarray, ...]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.hz_sum = np.zeros(self.n_hz)
        self.hz_count = np.zeros(self.n_hz, dtype=np.int64)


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
    ) -> None:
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
        if not (np.isfinite(horizon_s) and horizon_s > 0):
            raise ValueError(f"horizon_s must be > 0, got {horizon_s!r}")
        if not (np.isfinite(dt) and 0 < dt <= horizon_s):
            raise ValueError(f"dt must be in (0, horizon_s={horizon_s}], got {dt!r}")
        hz = np.asarray((horizon_s,) if horizons_s is None else tuple(horizons_s), dtype=float)
        if hz.ndim != 1 or hz.size == 0 or np.any(hz <= 0) or np.any(hz > horizon_s + _EPS_T):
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
        self.predictors: dict[str, Predictor] = models
        self.horizon_s = float(horizon_s)
        self.dt = float(dt)
        self.horizons_s = hz
        self.every = int(every)
        self.miss_threshold_m = float(miss_threshold_m)
        self.nll_min_var = float(nll_min_var)
        self.observe = bool(observe)
        self.points = points
        self._hz_list: list[float] = hz.tolist()  # for bisect
        self._pending: list[_Batch] = []  # in issue order
        self._columns: dict[tuple[int, ...], _Columns] = {}  # by the models' mode counts
        self._totals: dict[str, _Totals] = {}
        self._steps = 0
        self._index: MapIndex | None = None  # of the last scene's lane map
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
        self._pending = []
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

    def _issue(self, scene: Scene, predictions: Mapping[str, Prediction] | None) -> None:
        """Store the predictions of every model made on `scene`, one `_Batch` per time grid."""
        rows = scene.valid  # [N0] bool
        ids = scene.ids[rows]
        # (model name, prediction) grouped by the kept time grid (normally one group: every
        # model predicts on the scorer's dt)
        grids: dict[tuple[float, ...], list[tuple[str, Prediction]]] = {}
        given = dict(predictions or {})
        missing = [name for name in self.predictors if given.get(name) is None]
        if missing:  # one joint call: models of equal plan parameters share their plan
            if scene.lanes is not None:
                self._index = MapIndex.reuse(self._index, scene.lanes)
            made = predict_together([self.predictors[name] for name in missing], scene,
                                    self.horizon_s, self.dt, index=self._index)
            given.update(zip(missing, made, strict=True))
        for name in self.predictors:
            p = given[name]
            t_keep = int(np.count_nonzero(p.times <= self.horizon_s + _EPS_T))  # a prefix
            if t_keep == 0 or p.times[t_keep - 1] < self.horizon_s - _EPS_T:
                raise ValueError(
                    f"prediction of {name!r} reaches {p.times[-1] if p.times.size else 0} s, "
                    f"the scorer needs horizon_s={self.horizon_s}"
                )
            # rows of the prediction are the scene's agents, in the scene's order
            if p.ids is not scene.ids and (
                p.ids.shape[0] != scene.num_agents or not np.array_equal(p.ids, scene.ids)
            ):
                raise ValueError(
                    f"prediction of {name!r} does not follow the scene's agent order"
                )
            grids.setdefault(tuple(p.times[:t_keep].tolist()), []).append((name, p))
        n = ids.shape[0]
        if n == 0:
            return
        sel = None if n == scene.num_agents else np.flatnonzero(rows)
        start = scene.position[rows]
        for times, members in grids.items():
            self._pending.append(self._batch(scene.time, times, members, ids, start, sel))

    def _batch(
        self,
        t_issue: float,
        times: tuple[float, ...],
        members: list[tuple[str, Prediction]],
        ids: np.ndarray,
        start: np.ndarray,
        sel: np.ndarray | None,
    ) -> _Batch:
        """The batch of the predictions `members` (name, prediction) on the time grid `times`
        [T] s (a prefix of theirs), for the rows `sel` (None = all) of the predictions: the
        agents `ids` [N] at `start` [N, 2] m."""
        if len(members) == 1:
            valid, prob = members[0][1].valid, members[0][1].prob
        else:
            valid = np.concatenate([p.valid for _, p in members], axis=1)
            prob = np.concatenate([p.prob for _, p in members], axis=1)
        if sel is not None:
            valid, prob = valid[sel], prob[sel]
        prob = np.where(valid, prob, 0.0)
        with np.errstate(divide="ignore"):
            logp = np.where(valid, np.log(np.maximum(prob, 1e-300)), -np.inf)
        modes = tuple(p.num_modes for _, p in members)
        cols = self._columns.get(modes)
        if cols is None:
            cols = self._columns[modes] = _Columns.of(modes)
        n, s, g, hr = ids.shape[0], logp.shape[1], len(members), self.horizons_s.size
        return _Batch(
            t_issue=t_issue,
            names=tuple(name for name, _ in members),
            ids=ids,
            times=list(times),
            start=start,
            means=tuple(p.mean for _, p in members),
            covs=tuple(p.cov for _, p in members),
            sel=sel,
            logp=logp,
            cols=cols,
            alive=np.ones(n, dtype=bool),
            err_sum=np.zeros((n, s)),
            err_last=np.zeros((n, s)),
            nll_sum=np.zeros((n, g)),
            hz_err=np.full((n, s, hr), np.nan),
            hz_nll=np.full((n, g, hr), np.nan),
        )

    def _evaluate(self, scene: Scene) -> None:
        """Evaluate every stored batch whose horizon has not passed against `scene`, and
        finalise those whose horizon is reached (or passed), in issue order."""
        now = scene.time
        still: list[_Batch] = []
        due: list[tuple[_Batch, float]] = []  # (batch, offset of now after its issue, s)
        close: list[_Batch] = []
        for b in self._pending:
            tau = now - b.t_issue
            if tau <= _EPS_T:
                still.append(b)
            elif tau > b.horizon + _EPS_T:  # the horizon passed between two steps
                close.append(b)
            else:
                due.append((b, tau))
                (close if tau >= b.horizon - _EPS_T else still).append(b)
        if due:
            self._score(scene, due)
        for b in close:
            self._finalize(b)
        self._pending = still

    def _score(self, scene: Scene, due: list[tuple[_Batch, float]]) -> None:
        """Add one evaluation point (the instant of `scene`) to each `(batch, tau)` of `due`.

        Every batch's interpolated mean and covariance are flattened into one `[R, ...]` array
        (R = sum of N * S over `due`) so that the displacement and the NLL take one set of
        numpy calls per step.
        """
        # where is each predicted agent now? (one vectorised id lookup for all batches)
        ids = _cat([b.ids for b, _ in due])  # [sum N]
        if scene.num_agents:
            order = np.argsort(scene.ids, kind="stable")
            sorted_ids = scene.ids[order]
            # searchsorted gives 0 .. size: clip the top (np.minimum, as np.clip is slower)
            k = np.minimum(np.searchsorted(sorted_ids, ids), sorted_ids.size - 1)
            row = order[k]
            found = (sorted_ids[k] == ids) & scene.valid[row]  # [sum N]
            truth = scene.position[row]  # [sum N, 2] m
        else:
            found = np.zeros(ids.shape[0], dtype=bool)
            truth = np.zeros((ids.shape[0], 2))
        means: list[np.ndarray] = []
        covs: list[np.ndarray] = []
        truths: list[np.ndarray] = []
        o = 0
        for b, tau in due:
            n, s = b.logp.shape
            b.alive &= found[o : o + n]
            mean, cov = _interpolate(b, tau)  # [N, S, 2], [N, S, 2, 2]
            means.append(mean.reshape(n * s, 2))
            covs.append(cov.reshape(n * s, 2, 2))
            truths.append(np.repeat(truth[o : o + n], s, axis=0))  # row n * S + s: agent n
            o += n
        mean_r, cov_r, truth_r = _cat(means), _cat(covs), _cat(truths)
        d = truth_r - mean_r
        err_r = np.hypot(d[:, 0], d[:, 1])  # [R] m
        # the bench's metric (glk_env.metrics), so online and offline NLL are one thing
        nll_r = gaussian_nll(mean_r, cov_r, truth_r, self.nll_min_var)  # [R]

        # mixture log-likelihood per (agent, model): the mode's own for M = 1 (logsumexp
        # over one mode is the identity); the models with M > 1 of all batches go through
        # one scipy logsumexp per distinct M (~70 us a call on arrays this small)
        mixtures: list[np.ndarray] = []
        blocks: dict[int, list[tuple[np.ndarray, np.ndarray, int]]] = {}
        o = 0
        for b, _ in due:
            n, s = b.logp.shape
            err = np.where(b.alive[:, None], err_r[o : o + n * s].reshape(n, s), 0.0)
            b.err_sum += err
            b.err_last = err
            logpdf = b.logp - nll_r[o : o + n * s].reshape(n, s)  # [N, S]
            o += n * s
            if not b.cols.multi:  # S = G
                mixtures.append(logpdf)
                continue
            mixture = np.empty((n, len(b.names)))
            models, cols = b.cols.uni
            if models.size:
                mixture[:, models] = logpdf[:, cols]
            for g, c0, c1 in b.cols.multi:
                blocks.setdefault(c1 - c0, []).append((logpdf[:, c0:c1], mixture, g))
            mixtures.append(mixture)
        for parts in blocks.values():
            # contiguous like the per-model `[N, M]` array, so the reduction order matches
            stacked = np.concatenate([blk for blk, _, _ in parts])
            with np.errstate(divide="ignore"):  # rows of invalid modes only: -inf
                lse = logsumexp(stacked, axis=1)
            o = 0
            for blk, mixture, g in parts:
                mixture[:, g] = lse[o : o + blk.shape[0]]
                o += blk.shape[0]

        for (b, tau), mixture in zip(due, mixtures, strict=True):
            nll = np.where(b.alive[:, None], -mixture, 0.0)  # [N, G]
            b.nll_sum += nll
            b.points += 1
            # "at or just before h": overwrite the slot of every reporting horizon >= tau
            # (a suffix, as horizons_s is sorted)
            j = bisect_left(self._hz_list, tau - _EPS_T)
            if j < len(self._hz_list):
                b.hz_err[:, :, j:] = b.err_last[:, :, None]
                if self.points == "horizons":
                    b.hz_nll[:, :, j:] = nll[:, :, None]

    def _finalize(self, b: _Batch) -> None:
        """Add the batch's complete agent-predictions to the totals of its models."""
        tots = [self._totals[name] for name in b.names]
        n_all = b.ids.shape[0]
        if b.points == 0:
            for tot in tots:
                tot.incomplete += n_all
            return
        n = int(np.count_nonzero(b.alive))
        for tot in tots:
            tot.incomplete += n_all - n
        if n == 0:
            return
        # the complete rows (a view of all rows in the common case, not a masked copy)
        done: np.ndarray | slice = b.alive if n < n_all else slice(None)
        mode_ok = np.isfinite(b.logp[done])  # [n, S]
        ade_modes = b.err_sum[done] / b.points  # [n, S]
        nll = b.nll_sum[done] / b.points  # [n, G]
        hz_modes = b.hz_err[done]  # [n, S, Hr]
        if self.points == "horizons":
            # mean over the reporting horizons (each: last evaluation point at or before it);
            # horizons before the first evaluation point are left out
            hn = b.hz_nll[done]  # [n, G, Hr]
            k = np.isfinite(hn).sum(axis=2)  # [n, G], same count for every mode of a model
            use = k > 0
            kk = np.maximum(k, 1)
            he_sum = np.where(np.isfinite(hz_modes), hz_modes, 0.0).sum(axis=2)  # [n, S]
            ade_modes = np.where(use[:, b.cols.model], he_sum / kk[:, b.cols.model], ade_modes)
            nll = np.where(use, np.where(np.isfinite(hn), hn, 0.0).sum(axis=2) / kk, nll)
        ade_modes = np.where(mode_ok, ade_modes, np.inf)
        fde_modes = np.where(mode_ok, b.err_last[done], np.inf)
        if not b.cols.multi:  # one column per model: its only mode is the minADE one
            ade, fde, hz = ade_modes, fde_modes, hz_modes  # [n, G], [n, G], [n, G, Hr]
        else:
            best = np.repeat(b.cols.start[None, :], n, axis=0)  # [n, G] column of minADE mode
            for g, c0, c1 in b.cols.multi:
                best[:, g] += np.argmin(ade_modes[:, c0:c1], axis=1)
            r = np.arange(n)[:, None]
            ade, hz = ade_modes[r, best], hz_modes[r, best]
            fde = np.minimum.reduceat(fde_modes, b.cols.start, axis=1)  # minFDE of each model
        # per model sums over the agents from contiguous `[G, n]` (`[G, n, Hr]`) arrays: the
        # same reduction order as a model's own `[n]` (`[n, Hr]`) array, so the totals do not
        # depend on which models are scored together
        ade_t = np.ascontiguousarray(ade.T)
        fde_t = np.ascontiguousarray(fde.T)
        nll_t = np.ascontiguousarray(nll.T)
        hz_t = np.ascontiguousarray(hz.transpose(1, 0, 2))
        ok = np.isfinite(hz_t)
        hz_sums = np.where(ok, hz_t, 0.0).sum(axis=1)  # [G, Hr]
        hz_counts = ok.sum(axis=1)
        sums = zip(ade_t.sum(axis=1).tolist(), fde_t.sum(axis=1).tolist(),
                   nll_t.sum(axis=1).tolist(),
                   (fde_t > self.miss_threshold_m).sum(axis=1).tolist(),
                   strict=True)
        t_issue = np.full(n, b.t_issue)
        ids = b.ids[done]
        for g, (tot, (ade_s, fde_s, nll_s, misses)) in enumerate(zip(tots, sums, strict=True)):
            tot.complete += n
            tot.ade_sum += ade_s
            tot.fde_sum += fde_s
            tot.misses += misses
            tot.nll_sum += nll_s
            tot.hz_sum += hz_sums[g]
            tot.hz_count += hz_counts[g]
            tot.parts.append((t_issue, ids, ade_t[g], fde_t[g], nll_t[g], hz_t[g]))

    # --------------------------------------------------------------------------------------
    def running(self) -> dict[str, dict[str, Any]]:
        """Per model, over the episode so far: `ade`, `fde` (m), `horizon_errors` (tuple, m,
        one per `horizons_s`), `horizons_s`, `complete`, `incomplete`, `pending`
        (agent-predictions still waiting for their horizon). Undefined values are None
        rather than NaN: `ade` and `fde` stay None until a first prediction is complete (its
        horizon has passed, `horizon_s` after the first issue), a per-horizon error until an
        evaluation point reaches that horizon. None rather than NaN, so that equal reports
        compare equal (gymnasium's determinism checks compare infos)."""
        pending = dict.fromkeys(self._totals, 0)
        for b in self._pending:
            for name in b.names:
                pending[name] += int(b.ids.shape[0])
        out: dict[str, dict[str, Any]] = {}
        horizons = tuple(float(h) for h in self.horizons_s)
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
                "pending": pending[name],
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
        for b in self._pending:
            for name in b.names:
                self._totals[name].incomplete += int(b.ids.shape[0])
        self._pending = []
        out = self.running()
        for name, tot in self._totals.items():
            c = tot.complete
            entry = out[name]
            entry.pop("pending")
            entry["miss_rate"] = tot.misses / c if c else None
            entry["nll"] = tot.nll_sum / c if c else None
        return out


def _interpolate(b: _Batch, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean `[N, S, 2]` m and position covariance `[N, S, 2, 2]` m^2 of a batch at offset
    `tau` (s, > 0; clipped to the horizon), linear in time; at offset 0 the mean is the
    position at issue and the covariance is zero (the position is known). The grid index and
    the weight are Python scalars, computed once for all the batch's models."""
    times = b.times
    t = min(tau, times[-1])  # tau > 0: only the top of [0, horizon] can clip
    k = bisect_left(times, t - _EPS_T)  # first grid point >= t
    t1 = times[k]
    m1, c1 = _at(b, k)
    if abs(t1 - t) <= _EPS_T:
        return m1, c1
    if k == 0:
        w = t / t1
        return (1.0 - w) * b.start[:, None, :] + w * m1, w * c1
    t0 = times[k - 1]
    w = (t - t0) / (t1 - t0)
    m0, c0 = _at(b, k - 1)
    return (1.0 - w) * m0 + w * m1, (1.0 - w) * c0 + w * c1


def _at(b: _Batch, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean `[N, S, 2]` m and position covariance `[N, S, 2, 2]` m^2 of the batch's stored
    agents at grid point `k`, its models' modes side by side."""
    if len(b.means) == 1:
        m, c = b.means[0][:, :, k, :2], b.covs[0][:, :, k, :2, :2]
    else:
        m = np.concatenate([x[:, :, k, :2] for x in b.means], axis=1)
        c = np.concatenate([x[:, :, k, :2, :2] for x in b.covs], axis=1)
    return (m, c) if b.sel is None else (m[b.sel], c[b.sel])


def _cat(parts: list[np.ndarray]) -> np.ndarray:
    """`np.concatenate(parts)` along axis 0, without the copy for a single part."""
    return parts[0] if len(parts) == 1 else np.concatenate(parts)
