"""Runtime TD-gap monitor: a sliding window of TD errors, its exact W1 to a reference TD law, and
an ok / alarm state with hysteresis; plus a Gymnasium wrapper that hands control to a fallback
controller while in alarm, and the two baselines it is measured against (`certify monitor`).

Reference: the TD errors of the policy on clean (or final-curriculum-stage) flight, represented by
`ref_points` quantiles (exact when the reference has at most that many samples). W1(window,
reference) is exact for that pair and updated incrementally (`certify.stats.w1_stream`).

Thresholds:
- `calibrate_threshold` / certify.monitor.calibration: from clean episodes, the order statistic of
  their per-episode maxima of the window statistic with a stated false-alarm guarantee (conformal,
  marginal: P(false alarm in a new episode) <= α on average over calibrations; PAC: <= α with
  probability >= 1 - δ over the calibration drawn);
(eq. 41's δ at a return-gap tolerance is no threshold for this statistic: it is a distance between
pooled TD laws, while the monitor's is a 50-step window's distance, whose clean value is 7-600x
larger from sampling alone, so such a threshold alarmed on every clean episode; it was removed.)

A non-finite TD error never raises inside the control loop: it is counted (`nonfinite`), kept
out of the window, and raises the alarm, which then stays latched for at least `nonfinite_latch`
finite updates (intermittent NaNs would otherwise flip control between policy and fallback).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from numba import njit

from certify.stats.w1_stream import MAX_REF_POINTS, SlidingW1, count

WARMING, OK, ALARM = 0, 1, 2
_STATUS = ("warming up", "ok", "alarm")


@dataclass
class MonitorState:
    step: int
    w1: float | None
    status: str  # "warming up" | "ok" | "alarm"
    threshold: float
    nonfinite: int = 0  # non-finite TD errors seen since the last reset


@njit(cache=True)
def _decide(w1, finite, alarm, threshold, hysteresis, status, event, latch, since):
    """Hysteresis over a batch: status[k] in {WARMING, OK, ALARM}; event[k] = 1 alarm raised,
    -1 cleared, 0 neither. Non-finite entries raise (or keep) the alarm, and it cannot clear until
    `latch` finite updates have followed the last one; since[0] counts them across batches.
    Returns the final alarm."""
    for k in range(w1.size):
        event[k] = 0
        if not finite[k]:
            if not alarm:
                event[k] = 1
            alarm = True
            since[0] = 0
            status[k] = ALARM
            continue
        since[0] += 1
        d = w1[k]
        if np.isnan(d):
            status[k] = ALARM if alarm else WARMING
            continue
        if not alarm and d > threshold:
            alarm = True
            event[k] = 1
        elif alarm and d < hysteresis * threshold and since[0] >= latch:
            alarm = False
            event[k] = -1
        status[k] = ALARM if alarm else OK
    return alarm


@dataclass
class MonitorBatch:
    """The states after each TD error of a batch, as arrays (cheap at any batch size)."""

    step: np.ndarray  # (k,) int
    w1: np.ndarray  # (k,) nan while warming up
    status: np.ndarray  # (k,) 0 warming up, 1 ok, 2 alarm
    nonfinite: np.ndarray  # (k,) running count
    threshold: float

    def states(self) -> list[MonitorState]:
        return [MonitorState(int(s), None if np.isnan(d) else float(d), _STATUS[c], self.threshold, int(n))
                for s, d, c, n in zip(self.step, self.w1, self.status, self.nonfinite, strict=True)]  # fmt: skip


class TDGapMonitor:
    """See the module docstring. `update(td)` pushes one TD error, `update_many(tds)` a batch
    (identical states to one-by-one updates); both return MonitorState(s)."""

    def __init__(
        self,
        reference_td,
        threshold: float,
        window: int = 200,
        hysteresis: float = 0.8,
        min_samples: int = 50,
        ref_points: int = 1000,
        on_alarm: Callable[[MonitorState], None] | None = None,
        on_clear: Callable[[MonitorState], None] | None = None,
        nonfinite_latch: int | None = None,
    ) -> None:
        ref = np.sort(np.asarray(reference_td, dtype=np.float64).reshape(-1))
        if ref.size == 0 or not np.all(np.isfinite(ref)):
            raise ValueError("the reference TD sample must be non-empty and finite")
        ref_points = count("ref_points", ref_points, MAX_REF_POINTS)
        if not (isinstance(threshold, int | float) and math.isfinite(threshold) and threshold > 0):
            raise ValueError(f"threshold must be a finite number > 0, got {threshold!r}")
        if not (isinstance(hysteresis, int | float) and 0 < hysteresis <= 1):
            raise ValueError(f"hysteresis must be in (0, 1], got {hysteresis!r}")
        if ref.size > ref_points:
            u = (np.arange(ref_points) + 0.5) / ref_points
            ref = np.quantile(ref, u, method="inverted_cdf")
        self.reference = ref
        self.threshold, self.hysteresis = float(threshold), float(hysteresis)
        self._w1 = SlidingW1(ref, window, min_samples)  # validates window and min_samples
        self.window, self.min_samples = self._w1.window, self._w1.min_samples
        self.on_alarm, self.on_clear = on_alarm, on_clear
        # default: a whole window of finite TD errors after the last non-finite one
        self.nonfinite_latch = count("nonfinite_latch", self.window if nonfinite_latch is None else nonfinite_latch,
                                     MAX_REF_POINTS * 10)  # fmt: skip
        self.reset()

    def reset(self) -> None:
        """Forget the window, the alarm, the step count and the non-finite count."""
        self._w1.reset()
        self.alarm = False
        self.step = 0
        self.nonfinite = 0
        self._since_nonfinite = np.array([np.iinfo(np.int64).max // 2], dtype=np.int64)
        self._last: float | None = None

    def current_w1(self) -> float | None:
        return self._last

    def update(self, td: float) -> MonitorState:
        return self.update_many(np.array([td], dtype=np.float64)).states()[0]

    def update_many(self, tds) -> MonitorBatch:
        """Push a batch of TD errors; the result equals that of one-by-one updates (callbacks
        included, called in order)."""
        v = np.asarray(tds, dtype=np.float64).reshape(-1)
        finite = np.isfinite(v)
        w = np.full(v.size, np.nan)
        if finite.any():
            w[finite] = self._w1.push_many(v[finite])
        if not finite.all():  # a non-finite entry leaves the window as it was: carry the last value
            last = np.nan if self._last is None else self._last
            for k in range(v.size):
                if finite[k]:
                    last = w[k]
                else:
                    w[k] = last
        status = np.empty(v.size, dtype=np.int8)
        event = np.empty(v.size, dtype=np.int8)
        self.alarm = bool(_decide(w, finite, self.alarm, self.threshold, self.hysteresis, status, event,
                                  self.nonfinite_latch, self._since_nonfinite))  # fmt: skip
        steps = self.step + np.arange(1, v.size + 1)
        nonfinite = self.nonfinite + np.cumsum(~finite)
        self.step += v.size
        self.nonfinite = int(nonfinite[-1]) if v.size else self.nonfinite
        if v.size and not np.isnan(w[-1]):
            self._last = float(w[-1])
        batch = MonitorBatch(steps, w, status, nonfinite, self.threshold)
        if (self.on_alarm or self.on_clear) and event.any():
            states = batch.states()
            for k in np.flatnonzero(event):
                cb = self.on_alarm if event[k] > 0 else self.on_clear
                if cb:
                    cb(states[k])
        return batch


# -- calibration and the baselines -------------------------------------------------------------


def calibrate_threshold(clean_maxima, false_alarm: float) -> dict:
    """The conformal (marginal) threshold: certify.monitor.calibration.conformal_threshold; the
    training-conditional one is calibration.pac_threshold."""
    from .calibration import conformal_threshold

    return conformal_threshold(clean_maxima, false_alarm)


def w1_path(reference, tds, window: int, min_samples: int) -> np.ndarray:
    """The TD monitor's statistic after every step of one episode (nan while warming up)."""
    return SlidingW1(reference, window, min_samples).push_many(np.asarray(tds, dtype=np.float64))


def cusum_path(tds, mean: float, std: float, drift: float = 0.5) -> np.ndarray:
    """Two-sided CUSUM of the standardized TD errors z = (δ - mean)/std:
    S⁺ = max(0, S⁺ + z - k), S⁻ = max(0, S⁻ - z - k); the statistic is max(S⁺, S⁻)."""
    z = (np.asarray(tds, dtype=np.float64) - mean) / max(std, 1e-12)
    out = np.empty(z.size)
    sp = sm = 0.0
    for t, v in enumerate(z):
        sp = max(0.0, sp + v - drift)
        sm = max(0.0, sm - v - drift)
        out[t] = max(sp, sm)
    return out


def innovation_path(perceived: np.ndarray, true: np.ndarray, window: int = 10) -> np.ndarray:
    """The physics baseline, which needs no learning: the dead-reckoning drift check. Over the last
    `window` steps, the change of the GNSS position against the displacement the UAV flew by its
    own commands (exact here: the kinematics are known),
        r_t = |(P̃_t - P̃_{t-w}) - (P_t - P_{t-w})| = |b_t - b_{t-w} + n_t - n_{t-w}|,
    so a drifting or jumping bias accumulates while receiver noise does not. perceived, true:
    (T + 1, 3) at reset and after each step. Returns (T,), entry t-1 for step t (nan for t < w)."""
    innov = np.asarray(perceived, dtype=np.float64) - np.asarray(true, dtype=np.float64)
    T = innov.shape[0] - 1
    out = np.full(T, np.nan)
    if T >= window:
        out[window - 1 :] = np.linalg.norm(innov[window:] - innov[:-window], axis=1)
    return out


def anchored_drift_path(perceived: np.ndarray, true: np.ndarray, window: int = 10) -> np.ndarray:
    """The drift check anchored at reset, for biases that drift too slowly for a fixed window:
    the mean innovation over the last `window` steps against its mean over the first `window`,
        a_t = |mean(P̃ - P)[t-w+1..t] - mean(P̃ - P)[0..w-1]| ≈ |b_t - b_0| (noise / sqrt(w) each),
    so the whole drift since reset counts, however slowly it came. A bias that is constant from
    reset gives 0: with the UAV's own information it is indistinguishable from another start
    (docs/MONITOR.md). perceived, true: (T + 1, 3). Returns (T,), entry t-1 for step t (nan while
    t < w - 1). O(T) (cumulative sums)."""
    innov = np.asarray(perceived, dtype=np.float64) - np.asarray(true, dtype=np.float64)
    T = innov.shape[0] - 1
    out = np.full(T, np.nan)
    if T + 1 < window or T < 1:
        return out
    cs = np.concatenate([np.zeros((1, 3)), np.cumsum(innov, axis=0)])
    means = (cs[window:] - cs[:-window]) / window  # means[j] = mean of innov[j..j+w-1], j = 0..T+1-w
    drift = np.linalg.norm(means - means[0], axis=1)  # at step t = j + w - 1
    first = window - 1  # the first step with a full window (the anchor's own, drift 0)
    out[max(first, 1) - 1 :] = drift[max(first, 1) - first :]
    return out


class TDGapFallback(gym.Wrapper):
    """Monitor the policy's TD errors (Algorithm 2 form, online critic, bootstrap with
    `next_actor`) and apply `fallback`'s action instead of the proposed one while the monitor is in
    alarm. info gains `td_error`, `monitor_w1`, `monitor_status` and `controller`.

    Build it with `TDGapFallback.for_policy(env, bundle, ...)`: the TD form (the bootstrap action,
    the mixture (1-α)μ + αμ̄ for action-robust and CurAd policies, and γ) is then the one the
    report's reference TD law was computed with (`certify.bounds.telescoping.td_form`), so the live and
    the reference laws cannot differ in form."""

    @classmethod
    def for_policy(cls, env: gym.Env, bundle, monitor: TDGapMonitor, fallback, navigate=None) -> TDGapFallback:
        from certify.bounds.telescoping import td_form

        next_actor, gamma = td_form(bundle)
        return cls(env, bundle.actor, bundle.critic, monitor, fallback, gamma=gamma, next_actor=next_actor,
                   navigate=navigate)  # fmt: skip

    def __init__(
        self, env: gym.Env, actor, critic, monitor: TDGapMonitor, fallback, gamma: float = 0.99, next_actor=None,
        navigate: Callable[[bool], None] | None = None,
    ):
        super().__init__(env)
        self.actor, self.critic, self.monitor, self.fallback = actor, critic, monitor, fallback
        self.next_actor = next_actor or actor
        self.gamma = gamma
        # called before every env step with whether the fallback flies it: a fallback that also
        # changes how the env navigates (a margin around the obstacles) switches it here
        self.navigate = navigate
        self._obs = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        self.monitor.reset()
        if not np.isfinite(np.asarray(obs, dtype=np.float64)).all():
            self.monitor.update(math.nan)  # a sensor that gives no number is an alarm from the first step
        return obs, info

    @torch.no_grad()
    def step(self, action):
        """`action` is the policy's proposal; the fallback's replaces it while in alarm, and on any
        step whose observation or proposal is not finite (a NaN never reaches the env). A fallback
        that itself gives a non-finite action raises ValueError before the env is stepped."""
        obs = self._obs
        proposed = np.asarray(action, dtype=np.float64)
        unusable = not (np.isfinite(np.asarray(obs, dtype=np.float64)).all() and np.isfinite(proposed).all())
        use_fallback = self.monitor.alarm or unusable
        a = np.asarray(self.fallback(obs), dtype=np.float64) if use_fallback else proposed
        if not np.isfinite(a).all():
            raise ValueError("the fallback gave a non-finite action; it must act without a usable observation")
        if self.navigate is not None:
            self.navigate(use_fallback)
        obs2, r, term, trunc, info = self.env.step(a)
        s = torch.as_tensor(obs, dtype=torch.float32)[None]
        s2 = torch.as_tensor(obs2, dtype=torch.float32)[None]
        q = self.critic(s, torch.as_tensor(a, dtype=torch.float32)[None])
        q2 = self.critic(s2, self.next_actor(s2))
        td = math.nan if unusable else float(r + self.gamma * (1.0 - float(term)) * q2 - q)
        state = self.monitor.update(td)
        info.update(td_error=td, monitor_w1=state.w1, monitor_status=state.status,
                    controller="fallback" if use_fallback else "policy")  # fmt: skip
        self._obs = obs2
        return obs2, r, term, trunc, info
