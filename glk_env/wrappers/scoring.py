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
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import logsumexp

from glk_env.metrics.probabilistic import COV_FLOOR_M2, gaussian_nll
from glk_env.predictors.base import Prediction, Predictor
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


@dataclass
class _Pending:
    """One issued prediction of one model, waiting for its truth. N agents, M modes."""

    t_issue: float
    ids: np.ndarray  # [N] int64
    times: np.ndarray  # [T] s after t_issue
    start: np.ndarray  # [N, M, 2] m, position at issue
    # the prediction's own arrays, not copied (predictions are never mutated); rows `sel`
    mean: np.ndarray  # [N0, M, T0 >= T, 4] m, m/s
    cov: np.ndarray  # [N0, M, T0, 4, 4]
    sel: np.ndarray | None  # [N] rows of mean/cov of the stored agents; None = all
    logp: np.ndarray  # [N, M] log mode probabilities (-inf for invalid modes)
    alive: np.ndarray  # [N] bool, observed at every step so far
    err_sum: np.ndarray  # [N, M] m
    err_last: np.ndarray  # [N, M] m
    nll_sum: np.ndarray  # [N]
    points: int = 0
    hz_err: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [N, M, Hr]
    hz_nll: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [N, Hr] (points="horizons")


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
    # per complete agent-prediction, one array per finalised record (see `prediction_errors`)
    parts: dict[str, list[np.ndarray]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.hz_sum = np.zeros(self.n_hz)
        self.hz_count = np.zeros(self.n_hz, dtype=np.int64)
        self.parts = {k: [] for k in _PER_PREDICTION}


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
        self._pending: dict[str, list[_Pending]] = {}
        self._totals: dict[str, _Totals] = {}
        self._steps = 0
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
        self._pending = {name: [] for name in self.predictors}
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
        # records issued together share their ids array: look each array up once per step
        lookup: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        order = np.argsort(scene.ids, kind="stable")
        for name in self.predictors:
            self._evaluate(name, scene, order, lookup)
        if self.observe:
            for pred in {id(p): p for p in self.predictors.values()}.values():
                pred.observe(scene)
        if self._steps % self.every == 0:
            rows = scene.valid
            ids = scene.ids[rows]
            start = scene.position[rows]
            for name, predictor in self.predictors.items():
                p = None if predictions is None else predictions.get(name)
                if p is None:
                    p = predictor.predict(scene, self.horizon_s, self.dt)
                self._issue(name, scene, p, rows, ids, start)
        self._steps += 1
        return self.running()

    def _issue(
        self,
        name: str,
        scene: Scene,
        p: Prediction,
        rows: np.ndarray,
        ids: np.ndarray,
        start: np.ndarray,
    ) -> None:
        t_keep = int(np.count_nonzero(p.times <= self.horizon_s + _EPS_T))  # a prefix
        if t_keep == 0 or p.times[t_keep - 1] < self.horizon_s - _EPS_T:
            raise ValueError(
                f"prediction of {name!r} reaches {p.times[-1] if p.times.size else 0} s, "
                f"the scorer needs horizon_s={self.horizon_s}"
            )
        # rows of the prediction are the scene's agents, in the scene's order
        if p.ids.shape[0] != scene.num_agents or not np.array_equal(p.ids, scene.ids):
            raise ValueError(f"prediction of {name!r} does not follow the scene's agent order")
        n = ids.shape[0]
        if n == 0:
            return
        valid = p.valid[rows]
        prob = np.where(valid, p.prob[rows], 0.0)
        with np.errstate(divide="ignore"):
            logp = np.where(valid, np.log(np.maximum(prob, 1e-300)), -np.inf)
        m = p.num_modes
        self._pending[name].append(
            _Pending(
                t_issue=scene.time,
                ids=ids,
                times=p.times[:t_keep],
                start=np.broadcast_to(start[:, None, :], (n, m, 2)),
                mean=p.mean,
                cov=p.cov,
                sel=None if n == scene.num_agents else np.flatnonzero(rows),
                logp=logp,
                alive=np.ones(n, dtype=bool),
                err_sum=np.zeros((n, m)),
                err_last=np.zeros((n, m)),
                nll_sum=np.zeros(n),
                hz_err=np.full((n, m, self.horizons_s.size), np.nan),
                hz_nll=np.full((n, self.horizons_s.size), np.nan),
            )
        )

    def _evaluate(
        self,
        name: str,
        scene: Scene,
        order: np.ndarray,
        lookup: dict[int, tuple[np.ndarray, np.ndarray]],
    ) -> None:
        still: list[_Pending] = []
        now = scene.time
        sorted_ids = scene.ids[order]
        for rec in self._pending[name]:
            tau = now - rec.t_issue
            if tau <= _EPS_T:
                still.append(rec)
                continue
            horizon = rec.times[-1]
            if tau > horizon + _EPS_T:  # the horizon passed between two steps
                self._finalize(name, rec)
                continue
            # where is each predicted agent now? (vectorised id lookup)
            hit = lookup.get(id(rec.ids))
            if hit is None:
                if scene.num_agents:
                    k = np.clip(np.searchsorted(sorted_ids, rec.ids), 0, sorted_ids.size - 1)
                    row = order[k]
                    hit = ((sorted_ids[k] == rec.ids) & scene.valid[row], scene.position[row])
                else:
                    hit = (np.zeros(rec.ids.shape[0], bool), np.zeros((rec.ids.shape[0], 2)))
                lookup[id(rec.ids)] = hit
            found, truth = hit  # [N], [N, 2]
            rec.alive &= found
            mean, cov = _interpolate_record(rec, tau)  # [N, M, 2], [N, M, 2, 2]
            d = truth[:, None, :] - mean
            err = np.hypot(d[..., 0], d[..., 1])  # [N, M]
            err = np.where(rec.alive[:, None], err, 0.0)
            rec.err_sum += err
            rec.err_last = err
            # the bench's metric (glk_env.metrics), so online and offline NLL are one thing
            nll = gaussian_nll(mean, cov, truth[:, None, :], self.nll_min_var)  # [N, M]
            logpdf = rec.logp - nll
            if logpdf.shape[1] == 1:
                mixture = logpdf[:, 0]
            else:
                with np.errstate(divide="ignore"):  # rows of invalid modes only: -inf
                    mixture = logsumexp(logpdf, axis=1)
            rec.nll_sum += np.where(rec.alive, -mixture, 0.0)
            rec.points += 1
            # "at or just before h": overwrite the slot of every reporting horizon >= tau
            upto = self.horizons_s >= tau - _EPS_T
            rec.hz_err[:, :, upto] = err[:, :, None]
            if self.points == "horizons":
                rec.hz_nll[:, upto] = np.where(rec.alive, -mixture, 0.0)[:, None]
            if tau >= horizon - _EPS_T:
                self._finalize(name, rec)
            else:
                still.append(rec)
        self._pending[name] = still

    def _finalize(self, name: str, rec: _Pending) -> None:
        tot = self._totals[name]
        if rec.points == 0:
            tot.incomplete += int(rec.ids.shape[0])
            return
        done = rec.alive
        tot.incomplete += int(np.count_nonzero(~done))
        n = int(np.count_nonzero(done))
        if n == 0:
            return
        mode_ok = np.isfinite(rec.logp[done])
        ade_modes = rec.err_sum[done] / rec.points  # [n, M]
        nll = rec.nll_sum[done] / rec.points  # [n]
        if self.points == "horizons":
            # mean over the reporting horizons (each: last evaluation point at or before it);
            # horizons before the first evaluation point are left out
            he, hn = rec.hz_err[done], rec.hz_nll[done]  # [n, M, Hr], [n, Hr]
            k = np.isfinite(hn).sum(axis=1)  # [n], same count for every mode
            use = k > 0
            kk = np.maximum(k, 1)
            ade_modes = np.where(use[:, None], np.where(np.isfinite(he), he, 0.0).sum(axis=2)
                                 / kk[:, None], ade_modes)
            nll = np.where(use, np.where(np.isfinite(hn), hn, 0.0).sum(axis=1) / kk, nll)
        ade_modes = np.where(mode_ok, ade_modes, np.inf)
        fde_modes = np.where(mode_ok, rec.err_last[done], np.inf)
        best = np.argmin(ade_modes, axis=1)
        ade = ade_modes[np.arange(n), best]
        fde = np.min(fde_modes, axis=1)
        hz = rec.hz_err[done][np.arange(n), best]  # [n, Hr]
        tot.complete += n
        tot.ade_sum += float(ade.sum())
        tot.fde_sum += float(fde.sum())
        tot.misses += int(np.count_nonzero(fde > self.miss_threshold_m))
        tot.nll_sum += float(nll.sum())
        ok = np.isfinite(hz)
        tot.hz_sum += np.where(ok, hz, 0.0).sum(axis=0)
        tot.hz_count += ok.sum(axis=0)
        parts = tot.parts
        parts["t_issue"].append(np.full(n, rec.t_issue))
        parts["ids"].append(rec.ids[done])
        parts["ade"].append(ade)
        parts["fde"].append(fde)
        parts["nll"].append(nll)
        parts["horizon_errors"].append(hz)

    # --------------------------------------------------------------------------------------
    def running(self) -> dict[str, dict[str, Any]]:
        """Per model, over the episode so far: `ade`, `fde` (m), `horizon_errors` (tuple, m,
        one per `horizons_s`), `horizons_s`, `complete`, `incomplete`, `pending`
        (agent-predictions still waiting for their horizon). Undefined values (nothing
        complete yet) are None rather than NaN, so equal reports compare equal (gymnasium's
        determinism checks compare infos)."""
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
                "pending": int(sum(r.ids.shape[0] for r in self._pending[name])),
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
        hr = self.horizons_s.size
        out: dict[str, np.ndarray] = {}
        for key in _PER_PREDICTION:
            if parts[key]:
                out[key] = np.concatenate(parts[key])
            elif key == "horizon_errors":
                out[key] = np.zeros((0, hr))
            else:
                out[key] = np.zeros(0, dtype=np.int64 if key == "ids" else np.float64)
        out["ids"] = out["ids"].astype(np.int64)
        return out

    def summary(self) -> dict[str, dict[str, Any]]:
        """Close the episode: pending predictions become incomplete. Per model: `ade`, `fde`
        (m), `miss_rate` (fraction of complete predictions with FDE > `miss_threshold_m`),
        `nll` (mean Gaussian NLL of the true positions, nats), `horizon_errors`, `complete`,
        `incomplete`. Values are None when nothing was complete."""
        for name in self.predictors:
            for rec in self._pending[name]:
                self._totals[name].incomplete += int(rec.ids.shape[0])
            self._pending[name] = []
        out = self.running()
        for name, tot in self._totals.items():
            c = tot.complete
            entry = out[name]
            entry.pop("pending")
            entry["miss_rate"] = tot.misses / c if c else None
            entry["nll"] = tot.nll_sum / c if c else None
        return out


def _interpolate_record(rec: _Pending, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean `[N, M, 2]` m and position covariance `[N, M, 2, 2]` m^2 of a stored prediction at
    offset t (s), linear in time; at offset 0 the mean is the position at issue and the
    covariance is zero (the position is known)."""
    times = rec.times
    t = float(np.clip(t, 0.0, times[-1]))
    k = int(np.searchsorted(times, t - _EPS_T))  # first grid point >= t

    def at(j: int) -> tuple[np.ndarray, np.ndarray]:
        m = rec.mean[:, :, j, :2]
        c = rec.cov[:, :, j, :2, :2]
        return (m, c) if rec.sel is None else (m[rec.sel], c[rec.sel])

    m1, c1 = at(k)
    t1 = times[k]
    if abs(t1 - t) <= _EPS_T:
        return m1, c1
    if k == 0:
        w = t / t1
        return (1.0 - w) * rec.start + w * m1, w * c1
    m0, c0 = at(k - 1)
    w = (t - times[k - 1]) / (t1 - times[k - 1])
    return (1.0 - w) * m0 + w * m1, (1.0 - w) * c0 + w * c1
