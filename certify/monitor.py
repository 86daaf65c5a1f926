"""Runtime TD-gap monitor: a sliding window of TD errors, its exact W1 to a reference TD law, and
an ok / alarm state with hysteresis; plus a Gymnasium wrapper that hands control to a fallback
controller while in alarm, and the two baselines it is measured against (`certify monitor`).

Reference: the TD errors of the policy on clean (or final-curriculum-stage) flight, represented by
`ref_points` quantiles (exact when the reference has at most that many samples). W1(window,
reference) is exact for that pair and updated incrementally (`certify.w1_stream`).

Thresholds:
- `calibrate_threshold`: from clean episodes, the order statistic of their per-episode maxima of
  the window statistic with a stated false-alarm guarantee (conformal: for a new clean episode
  exchangeable with the calibration ones, P(false alarm in the episode) <= α);
- `threshold_from_report`: the δ at which eq. 41 (with a report's lower-bound constants) reaches
  a tolerance on the return gap; like eq. 41 it rests on unproved steps (docs/THEORY.md).

A non-finite TD error never raises inside the control loop: it is counted (`nonfinite`), kept
out of the window, and raises the alarm.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from .w1_stream import MAX_REF_POINTS, SlidingW1


@dataclass
class MonitorState:
    step: int
    w1: float | None
    status: str  # "warming up" | "ok" | "alarm"
    threshold: float
    nonfinite: int = 0  # non-finite TD errors seen since the last reset


def _positive_int(name: str, v, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or not 1 <= v <= hi:
        raise ValueError(f"{name} must be an integer in 1..{hi}, got {v!r}")
    return int(v)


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
    ) -> None:
        ref = np.sort(np.asarray(reference_td, dtype=np.float64).reshape(-1))
        if ref.size == 0 or not np.all(np.isfinite(ref)):
            raise ValueError("the reference TD sample must be non-empty and finite")
        ref_points = _positive_int("ref_points", ref_points, MAX_REF_POINTS)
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
        self.reset()

    def reset(self) -> None:
        """Forget the window, the alarm, the step count and the non-finite count."""
        self._w1.reset()
        self.alarm = False
        self.step = 0
        self.nonfinite = 0
        self._last: float | None = None

    def current_w1(self) -> float | None:
        return self._last

    def _decide(self, d: float | None) -> MonitorState:
        if d is None:
            status = "alarm" if self.alarm else "warming up"
            return MonitorState(self.step, None, status, self.threshold, self.nonfinite)
        if not self.alarm and d > self.threshold:
            self.alarm = True
            state = MonitorState(self.step, d, "alarm", self.threshold, self.nonfinite)
            if self.on_alarm:
                self.on_alarm(state)
            return state
        if self.alarm and d < self.hysteresis * self.threshold:
            self.alarm = False
            state = MonitorState(self.step, d, "ok", self.threshold, self.nonfinite)
            if self.on_clear:
                self.on_clear(state)
            return state
        return MonitorState(self.step, d, "alarm" if self.alarm else "ok", self.threshold, self.nonfinite)

    def _nonfinite(self) -> MonitorState:
        self.nonfinite += 1
        raised = not self.alarm
        self.alarm = True
        state = MonitorState(self.step, self._last, "alarm", self.threshold, self.nonfinite)
        if raised and self.on_alarm:
            self.on_alarm(state)
        return state

    def update(self, td: float) -> MonitorState:
        return self.update_many(np.array([td], dtype=np.float64))[0]

    def update_many(self, tds) -> list[MonitorState]:
        v = np.asarray(tds, dtype=np.float64).reshape(-1)
        finite = np.isfinite(v)
        values = self._w1.push_many(v[finite]) if finite.any() else np.empty(0)
        out, k = [], 0
        for ok in finite:
            self.step += 1
            if not ok:
                out.append(self._nonfinite())
                continue
            d = values[k]
            k += 1
            self._last = None if np.isnan(d) else float(d)
            out.append(self._decide(self._last))
        return out


# -- calibration and the baselines -------------------------------------------------------------


def calibrate_threshold(clean_maxima, false_alarm: float) -> dict:
    """Threshold from the per-episode maxima of a detector's statistic on n clean episodes.

    The k-th smallest maximum, k = ceil((n + 1)(1 - α)): for a new clean episode exchangeable
    with the n calibration episodes, P(its maximum exceeds the threshold) <= α (conformal
    prediction, the split-conformal order-statistic bound; the guarantee is marginal over the
    calibration draw). Needs n >= 1/α - 1 episodes."""
    m = np.sort(np.asarray(clean_maxima, dtype=np.float64).reshape(-1))
    if not 0 < false_alarm < 1:
        raise ValueError(f"the false-alarm rate must be in (0, 1), got {false_alarm!r}")
    n = m.size
    k = math.ceil((n + 1) * (1 - false_alarm))
    if k > n:
        raise ValueError(f"{n} clean episodes cannot certify a false-alarm rate of {false_alarm:g}: "
                         f"need at least {math.ceil(1 / false_alarm - 1)}")  # fmt: skip
    t = float(m[k - 1])
    # strictly above: an alarm is raised when the statistic EXCEEDS the threshold
    return {"threshold": t, "k": k, "n": n, "false_alarm": false_alarm,
            "guarantee": f"statistical (conformal order statistic, k={k} of n={n}): P(false alarm per clean episode) <= {false_alarm:g}"}  # fmt: skip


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


def innovation_path(perceived: np.ndarray, displacement: np.ndarray, window: int = 10) -> np.ndarray:
    """The physics baseline, which needs no learning: the innovation r_t = |ΔP̃_t - ΔP_t| between
    the change of the GNSS position and the displacement the UAV flew by its own commands (dead
    reckoning: exact here, the kinematics are known), averaged over the last `window` steps.
    perceived: (T + 1, 3); displacement: (T, 3). Returns (T,)."""
    r = np.linalg.norm(np.diff(perceived, axis=0) - displacement, axis=1)
    c = np.cumsum(np.concatenate([[0.0], r]))
    k = np.arange(1, r.size + 1)
    lo = np.maximum(k - window, 0)
    return (c[k] - c[lo]) / (k - lo)


def threshold_from_report(report_path: str | Path, tolerance: float, attack: str | None = None) -> float:
    """δ* with Rad_K + C0·δ* + concentration = tolerance, C0 from the lower-bound constants of a
    `certify report` (its first certificate, or the named attack's)."""
    from common.files import MiB, loads_bounded, read_bytes_checked

    rep = loads_bounded(read_bytes_checked(report_path, "report", 256 * MiB).decode("utf-8"), str(report_path))
    certs = rep["certificates"]
    if attack is not None and not any(c["attack"] == attack for c in certs):
        raise ValueError(f"the report has no certificate for attack {attack!r}; it has {[c['attack'] for c in certs]}")
    cert = next(c for c in certs if c["attack"] == attack) if attack else certs[0]
    t = {x["id"]: x["value"] for x in cert["terms"]}  # by stable id, never by display label
    c0 = float(t["C0_lower_constants"])
    fixed = float(t["rad_K"]) + float(t["concentration_empirical"])
    if tolerance <= fixed:
        raise ValueError(
            f"tolerance {tolerance} is below the bound's sampling terms ({fixed:.4g}): no TD gap is allowed"
        )
    return (tolerance - fixed) / c0


class TDGapFallback(gym.Wrapper):
    """Monitor the policy's TD errors (Algorithm 2 form, online critic, bootstrap with
    `next_actor`) and apply `fallback`'s action instead of the proposed one while the monitor is in
    alarm. info gains `td_error`, `monitor_w1`, `monitor_status` and `controller`.

    Build it with `TDGapFallback.for_policy(env, bundle, ...)`: the TD form (the bootstrap action,
    the mixture (1-α)μ + αμ̄ for action-robust and CurAd policies, and γ) is then the one the
    report's reference TD law was computed with (`certify.telescoping.td_form`), so the live and
    the reference laws cannot differ in form."""

    @classmethod
    def for_policy(cls, env: gym.Env, bundle, monitor: TDGapMonitor, fallback) -> TDGapFallback:
        from .telescoping import td_form

        next_actor, gamma = td_form(bundle)
        return cls(env, bundle.actor, bundle.critic, monitor, fallback, gamma=gamma, next_actor=next_actor)

    def __init__(
        self, env: gym.Env, actor, critic, monitor: TDGapMonitor, fallback, gamma: float = 0.99, next_actor=None
    ):
        super().__init__(env)
        self.actor, self.critic, self.monitor, self.fallback = actor, critic, monitor, fallback
        self.next_actor = next_actor or actor
        self.gamma = gamma
        self._obs = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        self.monitor.reset()
        return obs, info

    @torch.no_grad()
    def step(self, action):
        """`action` is the policy's proposal; the fallback's replaces it while in alarm."""
        obs = self._obs
        use_fallback = self.monitor.alarm
        a = np.asarray(self.fallback(obs), dtype=np.float64) if use_fallback else np.asarray(action, dtype=np.float64)
        obs2, r, term, trunc, info = self.env.step(a)
        s = torch.as_tensor(obs, dtype=torch.float32)[None]
        s2 = torch.as_tensor(obs2, dtype=torch.float32)[None]
        q = self.critic(s, torch.as_tensor(a, dtype=torch.float32)[None])
        q2 = self.critic(s2, self.next_actor(s2))
        td = float(r + self.gamma * (1.0 - float(term)) * q2 - q)
        state = self.monitor.update(td)
        info.update(td_error=td, monitor_w1=state.w1, monitor_status=state.status,
                    controller="fallback" if use_fallback else "policy")  # fmt: skip
        self._obs = obs2
        return obs2, r, term, trunc, info
