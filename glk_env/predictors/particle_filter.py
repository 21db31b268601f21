"""Online estimation of every vehicle's IDM parameters with a particle filter (paper, Sec.
"Interactive Predictions": "We employ a particle filter for estimating the IDM parameters online
for each vehicle ... the IDM parameters associated with the particle possessing the highest weight
are employed").

Model, per vehicle, P particles `theta = (v0, s0, s1, T, a_max, b)` (`PARAM_NAMES`):

- Prior: independent uniforms over `IDMPrior` (defaults cover urban and highway drivers:
  v0 in [5, 25] m/s, s0 [1, 4] m, s1 [0, 3] m, T [0.5, 2] s, a_max [0.5, 3] m/s^2, b [1, 4] m/s^2).
- Parameters are static; the only process noise is the jitter after resampling.
- Measurement: the speed change between two observations dt apart. Each particle predicts
  `v_hat_t = max(v_{t-dt} + a_IDM(v_{t-dt}, gap_{t-dt}, v_lead_{t-dt}; theta) dt, 0)` from the
  observation at `t - dt` (the leader as observed then), and
  `w_i <- w_i * (exp(-(v_t - v_hat_t)^2 / (2 sigma^2)) + outlier_floor)`,
  `sigma^2 = speed_sigma^2 + (accel_sigma dt)^2` (speed noise plus unmodelled acceleration).
  The floor makes a single wild measurement (a track glitch) unable to wipe out the set.
- Only informative steps update the weights: the vehicle had a leader at `t - dt`. On a free road
  the predictor keeps the speed constant (the paper), so the free-road IDM term would only teach
  the filter about behaviour the predictor never uses.
- Observations closer than `update_interval_s` to the last used one are skipped (at 30 fps,
  consecutive speed differences are mostly measurement noise and strongly correlated); the pair
  used spans at least `update_interval_s`. Pairs longer than `forget_after_s` only re-anchor.
- Systematic resampling when the effective sample size `1 / sum w_i^2 < P / 2`, then Gaussian
  jitter (std `jitter` x prior range per parameter), clipped to the prior bounds.
- The estimate is the particle of highest weight *before* resampling at the last informative
  update (after resampling all weights are equal, so "highest weight" would be arbitrary);
  `method="mean"` gives the weighted mean instead.

State is kept per agent id across `update` calls in packed arrays; new ids get prior particles
on first sight, ids unseen for more than `forget_after_s` are dropped. Internally the particles
are stored as `[6, V, P]` (one contiguous `[V, P]` block per parameter, so the IDM arithmetic
runs on contiguous memory); `particles(ids)` returns the documented `[N, P, 6]` layout. The
per-particle kernel constants and weights are float32 (speed; see `_HOT`). Everything is
vectorised over vehicles x particles; a numpy `Generator` seeded with `seed` makes runs
repeatable (same seed + same data -> same numbers, also after `reset()`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glk_env.predictors import pf_kernels
from glk_env.predictors.idm import MAX_DECEL, MIN_GAP, PARAM_NAMES, V0_FLOOR
from glk_env.predictors.params import check_integer

__all__ = ["IDMParticleFilter", "IDMPrior", "systematic_resample"]

# The hot per-particle arrays (kernel constants, weights, scratch) are float32: exp and
# multiply over 100 x 500 run ~4x faster than in float64, and 7 significant digits are ample
# for speeds of a few m/s to 1e-3 and for likelihood ratios renormalised at every update.
# Parameters themselves (and everything returned) stay float64.
_HOT = np.float32


@dataclass(frozen=True)
class IDMPrior:
    """Uniform prior bounds of `(v0, s0, s1, T, a_max, b)`.

    Units: m/s, m, m, s, m/s^2, m/s^2.
    """

    low: tuple[float, float, float, float, float, float] = (5.0, 1.0, 0.0, 0.5, 0.5, 1.0)
    high: tuple[float, float, float, float, float, float] = (25.0, 4.0, 3.0, 2.0, 3.0, 4.0)

    def validate(self) -> None:
        lo = np.asarray(self.low, dtype=np.float64)
        hi = np.asarray(self.high, dtype=np.float64)
        if lo.shape != (6,) or hi.shape != (6,):
            raise ValueError(f"IDMPrior.low/high need 6 values {PARAM_NAMES}")
        for k, name in enumerate(PARAM_NAMES):
            if not (np.isfinite(lo[k]) and np.isfinite(hi[k]) and lo[k] <= hi[k]):
                raise ValueError(f"IDMPrior bounds of {name} must be finite with low <= high")
            floor = 0.0 if name in ("s0", "s1", "T") else 1e-3
            if lo[k] < floor:
                raise ValueError(f"IDMPrior.low of {name} must be >= {floor}, got {lo[k]}")

    @property
    def mean(self) -> np.ndarray:
        """`[6]` the prior mean."""
        return 0.5 * (np.asarray(self.low) + np.asarray(self.high))


def systematic_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling of every row of `weights [V, P]` (rows sum to 1).

    One uniform offset per row, positions `(u + i) / P`; returns `[V, P]` int particle indices.
    Vectorised over rows: row r's cumulative weights are shifted by r so one flat
    `searchsorted` serves all rows.
    """
    v, p = weights.shape
    if v == 0:
        return np.zeros((0, p), dtype=np.int64)
    cw = np.cumsum(weights, axis=1, dtype=np.float64)
    cw /= cw[:, -1:]
    u = rng.random((v, 1))
    # Positions (u + i) / P below cw_j: ceil(P cw_j - u); their differences count the copies
    # of particle j, and the row's counts sum to P (the last bin closes at P exactly).
    below = np.ceil(p * cw - u).astype(np.int64)
    np.clip(below, 0, p, out=below)
    below[:, -1] = p
    counts = np.diff(below, axis=1, prepend=0)
    return np.repeat(np.tile(np.arange(p), v), counts.ravel()).reshape(v, p)


def _derived(theta: np.ndarray) -> np.ndarray:
    """`[6, V, P]` per-particle constants of the IDM kernel from `theta [6, V, P]`.

    Rows: v0^-4, s1 / sqrt(v0), s0, T, 1 / (2 sqrt(a_max b)), a_max (floors as in `idm`).
    """
    v0 = np.maximum(theta[0], V0_FLOOR)
    inv_v0 = 1.0 / v0
    out = np.empty_like(theta)
    out[0] = (inv_v0 * inv_v0) ** 2
    out[1] = theta[2] * np.sqrt(inv_v0)
    out[2] = theta[1]
    out[3] = theta[3]
    out[4] = 0.5 / np.sqrt(np.maximum(theta[4] * theta[5], 1e-6))
    out[5] = theta[4]
    return out


def _idm_kernel(
    k: np.ndarray,
    v: np.ndarray,
    gap: np.ndarray,
    v_lead: np.ndarray,
    max_decel: float,
    out: np.ndarray | None = None,
    tmp: np.ndarray | None = None,
    clip_desired_gap: bool = False,
) -> np.ndarray:
    """`idm_acceleration` rearranged for the filter's hot loop, `[n, P]` m/s^2.

    `k [6, n, P]` from `_derived`; `v, gap, v_lead [n, 1]` (v >= 0, gap >= min_gap). With
    per-particle constants hoisted out:
    s* = s0 + (s1 / sqrt(v0)) sqrt(v) + v T + v (v - v_lead) / (2 sqrt(a_max b)),
    a = a_max [1 - v^4 v0^-4 - (s* / s)^2]; equal to `idm_acceleration` up to round-off.
    `out`, `tmp`: optional `[n, P]` buffers (in-place arithmetic avoids fresh pages).
    `clip_desired_gap`: `max(0, s*)` (see `glk_env.predictors.idm`).
    """
    shape = k.shape[1:]
    out = np.empty(shape) if out is None else out
    tmp = np.empty(shape) if tmp is None else tmp
    np.multiply(k[1], np.sqrt(v), out=out)  # s1 sqrt(v / v0)
    out += k[2]  # + s0
    np.multiply(k[3], v, out=tmp)
    out += tmp  # + v T
    np.multiply(k[4], v * (v - v_lead), out=tmp)
    out += tmp  # + v (v - v_lead) / (2 sqrt(a_max b))
    if clip_desired_gap:
        np.maximum(out, 0.0, out=out)  # s* = max(0, s*)
    out *= 1.0 / gap
    out *= out  # (s* / s)^2
    np.multiply(k[0], (v * v) ** 2, out=tmp)
    out += tmp  # + (v / v0)^4
    np.subtract(1.0, out, out=out)
    out *= k[5]  # a_max [1 - (v/v0)^4 - (s*/s)^2]
    np.maximum(out, -max_decel, out=out)
    return out


class IDMParticleFilter:
    """Per-vehicle particle filters over IDM parameters, batched over vehicles x particles.

    Args:
        num_particles: P per vehicle (>= 1).
        prior: uniform prior bounds.
        speed_sigma: speed measurement noise, m/s (> 0).
        accel_sigma: unmodelled acceleration noise, m/s^2 (>= 0); adds `(accel_sigma dt)^2`.
        outlier_floor: added to each Gaussian likelihood (>= 0), see the module docstring.
        jitter: std of the post-resampling jitter as a fraction of each prior range (>= 0).
        update_interval_s: minimum time between the two observations of an update, s (>= 0).
        forget_after_s: ids unseen this long are dropped; longer gaps only re-anchor, s (> 0).
        seed: seed of the numpy Generator.
        min_gap, max_decel, clip_desired_gap: as in `idm_acceleration` (the IDM each
            particle predicts with).
        backend: "numba" (the compiled update of `pf_kernels`) or "numpy" (the readable
            reference `_weigh_numpy`); both give the same numbers and random stream.
    """

    def __init__(
        self,
        num_particles: int = 500,
        *,
        prior: IDMPrior | None = None,
        speed_sigma: float = 0.15,
        accel_sigma: float = 0.5,
        outlier_floor: float = 1e-3,
        jitter: float = 0.02,
        update_interval_s: float = 0.1,
        forget_after_s: float = 3.0,
        seed: int | None = 0,
        min_gap: float = MIN_GAP,
        max_decel: float = MAX_DECEL,
        clip_desired_gap: bool = False,
        backend: str = "numba",
    ) -> None:
        num_particles = check_integer("num_particles", num_particles, 1)
        if backend not in ("numba", "numpy"):
            raise ValueError(f"IDMParticleFilter: backend must be 'numba' or 'numpy', "
                             f"got {backend!r}")
        self.backend = backend
        self.clip_desired_gap = bool(clip_desired_gap)
        values = {
            "speed_sigma": speed_sigma, "accel_sigma": accel_sigma,
            "outlier_floor": outlier_floor, "jitter": jitter,
            "update_interval_s": update_interval_s, "forget_after_s": forget_after_s,
            "min_gap": min_gap, "max_decel": max_decel,
        }
        strictly_positive = {"speed_sigma", "forget_after_s", "min_gap", "max_decel"}
        for name, value in values.items():
            ok = np.isfinite(value) and (value > 0 if name in strictly_positive else value >= 0)
            if not ok:
                raise ValueError(f"IDMParticleFilter: bad {name}={value!r}")
        self.prior = prior if prior is not None else IDMPrior()
        self.prior.validate()
        self.num_particles = int(num_particles)
        self.speed_sigma = float(speed_sigma)
        self.accel_sigma = float(accel_sigma)
        self.outlier_floor = float(outlier_floor)
        self.jitter = float(jitter)
        self.update_interval_s = float(update_interval_s)
        self.forget_after_s = float(forget_after_s)
        self.seed = seed
        self.min_gap = float(min_gap)
        self.max_decel = float(max_decel)
        self._low = np.asarray(self.prior.low, dtype=np.float64)[:, None, None]
        self._high = np.asarray(self.prior.high, dtype=np.float64)[:, None, None]
        self._prior_mean = self.prior.mean  # [6]
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget every vehicle and re-seed the generator."""
        self._rng = np.random.default_rng(self.seed)
        p = self.num_particles
        self._n = 0
        self._theta = np.zeros((6, 0, p))  # [6, cap, P]
        self._k = np.zeros((6, 0, p), _HOT)  # [6, cap, P] constants of the IDM kernel
        self._w = np.zeros((0, p), _HOT)  # [cap, P], rows sum to 1
        self._best = np.zeros((0, 6))  # [cap, 6]
        self._ids = np.zeros(0, dtype=np.int64)  # [cap]
        self._count = np.zeros(0, dtype=np.int64)  # informative updates
        self._last_seen = np.zeros(0)
        # The anchor: the observation the next update predicts from.
        self._a_time = np.zeros(0)
        self._a_v = np.zeros(0)
        self._a_gap = np.zeros(0)
        self._a_vlead = np.zeros(0)
        self._a_lead = np.zeros(0, dtype=bool)
        self._order = np.zeros(0, dtype=np.int64)
        self._sorted_ids = np.zeros(0, dtype=np.int64)  # _ids[:n][_order], kept by _reindex
        self._buf = np.empty((2, 0, p), _HOT)  # scratch [2, n, P] of `_weigh`

    @property
    def num_vehicles(self) -> int:
        return self._n

    @property
    def ids(self) -> np.ndarray:
        """`[V]` int64 the tracked ids (row order)."""
        return self._ids[: self._n].copy()

    def _rows(self, ids: np.ndarray) -> np.ndarray:
        """`[N]` row of each id, -1 when not tracked."""
        n = self._n
        if n == 0 or ids.size == 0:
            return np.full(ids.shape, -1, dtype=np.int64)
        return pf_kernels.lookup_rows(self._sorted_ids, self._order, ids)

    def _reindex(self) -> None:
        self._order = np.argsort(self._ids[: self._n], kind="stable")
        self._sorted_ids = self._ids[: self._n][self._order]

    def _grow(self, extra: int) -> None:
        cap = self._ids.shape[0]
        need = self._n + extra
        if need <= cap:
            return
        new_cap = max(need, 2 * cap, 16)

        def pad(a: np.ndarray, axis: int = 0) -> np.ndarray:
            shape = list(a.shape)
            shape[axis] = new_cap - cap
            return np.concatenate([a, np.zeros(shape, dtype=a.dtype)], axis=axis)

        self._theta = pad(self._theta, axis=1)
        self._k = pad(self._k, axis=1)
        for name in ("_w", "_best", "_ids", "_count", "_last_seen", "_a_time", "_a_v",
                     "_a_gap", "_a_vlead", "_a_lead"):
            setattr(self, name, pad(getattr(self, name)))

    def _compact(self, keep: np.ndarray) -> None:
        idx = np.flatnonzero(keep)
        k = idx.size
        self._theta[:, :k] = self._theta[:, idx]
        self._k[:, :k] = self._k[:, idx]
        for name in ("_w", "_best", "_ids", "_count", "_last_seen", "_a_time", "_a_v",
                     "_a_gap", "_a_vlead", "_a_lead"):
            arr = getattr(self, name)
            arr[:k] = arr[idx]
        self._n = k

    # ------------------------------------------------------------------ update

    def update(
        self,
        ids: np.ndarray,
        time: float,
        speed: np.ndarray,
        gap: np.ndarray,
        lead_speed: np.ndarray,
        has_leader: np.ndarray,
    ) -> None:
        """Take in one observation of N vehicles at `time` (s), in time order.

        Args:
            ids: `[N]` int agent ids (unique).
            time: s; calls with a time not after the previous one for an id skip that id.
            speed: `[N]` m/s.
            gap: `[N]` m bumper-to-bumper gap to the leader (ignored where no leader).
            lead_speed: `[N]` m/s (ignored where no leader).
            has_leader: `[N]` bool.
        """
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        n_obs = ids.shape[0]
        speed = np.asarray(speed, dtype=np.float64).reshape(n_obs)
        gap = np.asarray(gap, dtype=np.float64).reshape(n_obs)
        lead_speed = np.asarray(lead_speed, dtype=np.float64).reshape(n_obs)
        has_leader = np.asarray(has_leader, dtype=bool).reshape(n_obs)
        time = float(time)
        if not np.isfinite(time):
            raise ValueError(f"IDMParticleFilter.update: time must be finite, got {time!r}")
        if not np.all(np.isfinite(speed)):
            raise ValueError("IDMParticleFilter.update: speed has non-finite values")
        # Work in id order: prior draws, resampling and jitter take their random numbers row by
        # row, so the filter must not depend on the order in which a scene lists its agents
        # (the replay env lists the ego first, a recording by id). A missing leader makes
        # gap/lead_speed meaningless; they are made finite for the arithmetic.
        ids, speed, gap, lead_speed, lead_ok = pf_kernels.sorted_observations(
            ids, speed, gap, lead_speed, has_leader)

        rows = self._rows(ids)
        new = rows < 0
        if new.any():
            self._add(ids[new], time, speed[new], gap[new], lead_speed[new], lead_ok[new])
            rows = self._rows(ids)
            fresh = new
        else:
            fresh = new  # all False

        dt, due, informative = pf_kernels.due_updates(
            rows, fresh, time, self._a_time, self._a_lead,
            self.update_interval_s * (1.0 - 1e-9), self.forget_after_s)
        if informative.any():
            self._weigh(rows[informative], dt[informative], speed[informative])
        # Re-anchor every row whose interval elapsed (informative or not).
        stale_any = pf_kernels.reanchor(
            rows, due, time, speed, gap, lead_speed, lead_ok, self._a_time, self._a_v,
            self._a_gap, self._a_vlead, self._a_lead, self._last_seen, self._n,
            self.forget_after_s)
        if stale_any:
            stale = time - self._last_seen[: self._n] > self.forget_after_s
            self._compact(~stale)
            self._reindex()

    def _add(
        self,
        ids: np.ndarray,
        time: float,
        speed: np.ndarray,
        gap: np.ndarray,
        lead_speed: np.ndarray,
        lead: np.ndarray,
    ) -> None:
        k = ids.shape[0]
        self._grow(k)
        sl = slice(self._n, self._n + k)
        p = self.num_particles
        u = self._rng.random((6, k, p))
        self._theta[:, sl] = self._low + (self._high - self._low) * u
        self._k[:, sl] = _derived(self._theta[:, sl])
        self._w[sl] = 1.0 / p
        self._best[sl] = self.prior.mean
        self._ids[sl] = ids
        self._count[sl] = 0
        self._last_seen[sl] = time
        self._a_time[sl] = time
        self._a_v[sl] = speed
        self._a_gap[sl] = gap
        self._a_vlead[sl] = lead_speed
        self._a_lead[sl] = lead
        self._n += k
        self._reindex()

    def _weigh(self, rows: np.ndarray, dt: np.ndarray, v_obs: np.ndarray) -> None:
        """Bayes update of the given rows from their anchors to the observed speeds."""
        if self.backend == "numba":
            self._weigh_numba(rows, dt, v_obs)
        else:
            self._weigh_numpy(rows, dt, v_obs)

    def _weigh_numba(self, rows: np.ndarray, dt: np.ndarray, v_obs: np.ndarray) -> None:
        """`_weigh_numpy` with its arithmetic in `pf_kernels` (same block/gather choice)."""
        total = self._n
        block = 2 * rows.size >= total
        p = self.num_particles
        if block:
            # every row is renormalised, the rows given are multiplied by their likelihood
            state_rows = np.arange(total)
            upd = np.zeros(total, dtype=bool)
            upd[rows] = True
            dt_all = np.zeros(total)
            dt_all[rows] = dt
            vobs_all = np.zeros(total)
            vobs_all[rows] = v_obs
            dt, v_obs = dt_all, vobs_all
        else:
            state_rows = rows
            upd = np.ones(rows.size, dtype=bool)
        m = state_rows.size
        if self._buf.shape[1] < m:
            self._buf = np.empty((2, max(m, 2 * self._buf.shape[1]), p), _HOT)
        lik = self._buf[0, :m]
        pf_kernels.likelihood_exponent(
            self._k, state_rows, upd, self._a_v, self._a_gap, self._a_vlead, dt, v_obs,
            self.min_gap, self.max_decel, self.speed_sigma, self.accel_sigma,
            self.clip_desired_gap, lik,
        )
        np.exp(lik, out=lik)  # numpy's exp, as the reference (see pf_kernels)
        pf_kernels.posterior(
            lik, self._w, state_rows, upd, block, self.outlier_floor, self._theta,
            self._best, self._count,
        )
        w = self._w[:m] if block else lik
        # ESS = 1 / sum w^2; resample when ESS < P / 2
        ess = 1.0 / np.einsum("ij,ij->i", w, w)
        sub = np.flatnonzero((ess < 0.5 * p) & upd)
        if sub.size:
            u = self._rng.random((sub.size, 1))[:, 0]
            jitter = self.jitter > 0
            normal = (self._rng.standard_normal((6, sub.size, p)) if jitter
                      else np.zeros((6, 0, p)))
            pf_kernels.resample_rows(
                w, sub, state_rows[sub], u, normal, jitter, self._low[:, 0, 0],
                self._high[:, 0, 0], self.jitter * (self._high - self._low)[:, 0, 0],
                V0_FLOOR, self._theta, self._k,
            )
        if not block:
            self._w[rows] = w

    def _weigh_numpy(self, rows: np.ndarray, dt: np.ndarray, v_obs: np.ndarray) -> None:
        """Bayes update of the given rows (the readable reference of `_weigh_numba`).

        When at least half of the tracked rows are updated, the arithmetic runs over the whole
        contiguous block (rows left out get likelihood 1), which is cheaper than gathering.
        """
        total = self._n
        block = 2 * rows.size >= total
        if block:
            n = total
            pick: slice | np.ndarray = slice(0, n)
            mask = np.zeros(n, dtype=bool)
            mask[rows] = True
            dt_all = np.zeros(n)
            dt_all[rows] = dt
            vobs_all = self._a_v[:n].copy()
            vobs_all[rows] = v_obs
            dt, v_obs = dt_all, vobs_all
            upd = np.flatnonzero(mask)
        else:
            n = rows.size
            pick = rows
            mask = np.ones(n, dtype=bool)
            upd = np.arange(n)
        if self._buf.shape[1] < n:
            self._buf = np.empty((2, max(n, 2 * self._buf.shape[1]), self.num_particles), _HOT)
        a, tmp = self._buf[0, :n], self._buf[1, :n]
        v_prev = np.maximum(self._a_v[pick], 0.0).astype(_HOT)[:, None]
        _idm_kernel(
            self._k[:, pick], v_prev,
            np.maximum(self._a_gap[pick], self.min_gap).astype(_HOT)[:, None],
            np.maximum(self._a_vlead[pick], 0.0).astype(_HOT)[:, None], self.max_decel,
            out=a, tmp=tmp, clip_desired_gap=self.clip_desired_gap,
        )
        dtc = dt.astype(_HOT)[:, None]
        # v_hat_t = max(v_{t-dt} + a dt, 0); then the error v_t - v_hat_t
        a *= dtc
        a += v_prev
        np.maximum(a, 0.0, out=a)
        np.subtract(v_obs.astype(_HOT)[:, None], a, out=a)
        # w_i <- w_i (exp(-(v_t - v_hat)^2 / (2 sigma^2)) + floor),
        # sigma^2 = speed_sigma^2 + (accel_sigma dt)^2
        a *= a
        a *= -0.5 / (self.speed_sigma**2 + (self.accel_sigma * dtc) ** 2)
        np.exp(a, out=a)
        a += self.outlier_floor
        if block and upd.size < n:
            a[~mask] = 1.0  # rows without an update keep their weights
        if block:
            w = self._w[:n]
            w *= a
        else:
            w = a
            w *= self._w[pick]
        w /= w.sum(axis=1, keepdims=True)
        state_rows = upd if block else rows  # rows of the state arrays that were updated
        best = np.argmax(w[upd], axis=1)
        self._best[state_rows] = self._theta[:, state_rows, best].T
        self._count[state_rows] += 1
        # ESS = 1 / sum w^2; resample when ESS < P / 2
        ess = 1.0 / np.einsum("ij,ij->i", w, w)
        low = (ess < 0.5 * self.num_particles) & mask
        if np.any(low):
            sub = np.flatnonzero(low)  # positions in w
            srows = sub if block else rows[sub]  # rows of the state arrays
            idx = systematic_resample(w[sub], self._rng)  # [m, P]
            th = np.take_along_axis(self._theta[:, srows], idx[None], axis=2)
            if self.jitter > 0:
                scale = self.jitter * (self._high - self._low)
                th = th + scale * self._rng.standard_normal(th.shape)
                th = np.clip(th, self._low, self._high)
            self._theta[:, srows] = th
            self._k[:, srows] = _derived(th)
            w[sub] = 1.0 / self.num_particles
        if not block:
            self._w[rows] = w

    # ------------------------------------------------------------------ queries

    def estimate(self, ids: np.ndarray, method: str = "best") -> tuple[np.ndarray, np.ndarray]:
        """Parameters of the given vehicles.

        Args:
            ids: `[N]` int agent ids.
            method: "best" (highest-weight particle at the last informative update, the paper)
                or "mean" (weighted mean of the current particles).

        Returns:
            `(theta [N, 6], informative [N])`: parameters in `PARAM_NAMES` order (the prior mean
            for untracked ids) and the number of informative updates seen (0 if untracked).
        """
        if method not in ("best", "mean"):
            raise ValueError(f"method must be 'best' or 'mean', got {method!r}")
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        rows = self._rows(ids)
        if method == "best":
            return pf_kernels.best_estimate(rows, self._best, self._count, self._prior_mean)
        known = rows >= 0
        r = np.where(known, rows, 0)
        out = np.broadcast_to(self.prior.mean, (ids.shape[0], 6)).copy()
        count = np.zeros(ids.shape[0], dtype=np.int64)
        if self._n and np.any(known):
            vals = np.einsum("kvp,vp->vk", self._theta[:, r], self._w[r])
            out[known] = vals[known]
            count[known] = self._count[r[known]]
        return out, count

    def particles(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`(theta [N, P, 6], weights [N, P])` of tracked ids; KeyError naming an unknown id."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        rows = self._rows(ids)
        if np.any(rows < 0):
            raise KeyError(f"IDMParticleFilter does not track id {int(ids[rows < 0][0])}")
        return np.moveaxis(self._theta[:, rows], 0, -1).copy(), self._w[rows].astype(np.float64)
