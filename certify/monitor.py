"""Runtime TD-gap monitor: a sliding window of TD errors, its exact W1 to a reference TD law, and
an ok / alarm state with hysteresis; plus a Gymnasium wrapper that hands control to a fallback
controller while in alarm.

Reference: the TD errors of the final curriculum stage (td_samples.npz of `certify report`),
represented by `ref_points` quantiles (an approximation of the reference law by its quantile
function at that resolution, exact when the reference has at most that many samples).
W1(window, reference) is exact for that pair: with the window full, the u-axis is cut once at
the union of both quantile breakpoints, so each step costs O(window + ref_points) in numpy.
Threshold: the δ at which eq. 41 (with the constants of a report) reaches a tolerance on the
return gap, `threshold_from_report`; like eq. 41 it rests on unproved steps (docs/THEORY.md).
"""

from __future__ import annotations

import bisect
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from .wasserstein import w1


@dataclass
class MonitorState:
    step: int
    w1: float | None
    status: str  # "warming up" | "ok" | "alarm"
    threshold: float


class TDGapMonitor:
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
        if not (threshold > 0 and 0 < hysteresis <= 1 and 1 <= min_samples <= window):
            raise ValueError("need threshold > 0, 0 < hysteresis <= 1 and 1 <= min_samples <= window")
        if ref.size > ref_points:
            u = (np.arange(ref_points) + 0.5) / ref_points
            ref = np.quantile(ref, u, method="inverted_cdf")
        self.reference = ref
        self.threshold, self.hysteresis = float(threshold), float(hysteresis)
        self.window, self.min_samples = int(window), int(min_samples)
        self.on_alarm, self.on_clear = on_alarm, on_clear
        self._fifo: deque[float] = deque()
        self._sorted: list[float] = []
        self.alarm = False
        self.step = 0
        # pieces of the u-axis on which both quantile functions are constant (window full)
        m, w = ref.size, self.window
        cuts = np.union1d(np.arange(m + 1) / m, np.arange(w + 1) / w)
        mids = 0.5 * (cuts[:-1] + cuts[1:])
        self._len = np.diff(cuts)
        self._ref_val = ref[np.minimum((mids * m).astype(np.int64), m - 1)]
        self._win_idx = np.minimum((mids * w).astype(np.int64), w - 1)

    def current_w1(self) -> float | None:
        n = len(self._sorted)
        if n < self.min_samples:
            return None
        if n < self.window:
            return w1(np.asarray(self._sorted), self.reference)
        return float(np.dot(self._len, np.abs(np.asarray(self._sorted)[self._win_idx] - self._ref_val)))

    def update(self, td: float) -> MonitorState:
        """Push one TD error; returns the state after it."""
        td = float(td)
        if not np.isfinite(td):
            raise ValueError(f"TD error must be finite, got {td}")
        self.step += 1
        self._fifo.append(td)
        bisect.insort(self._sorted, td)
        if len(self._fifo) > self.window:
            old = self._fifo.popleft()
            del self._sorted[bisect.bisect_left(self._sorted, old)]
        d = self.current_w1()
        if d is None:
            return MonitorState(self.step, None, "warming up", self.threshold)
        if not self.alarm and d > self.threshold:
            self.alarm = True
            state = MonitorState(self.step, d, "alarm", self.threshold)
            if self.on_alarm:
                self.on_alarm(state)
            return state
        if self.alarm and d < self.hysteresis * self.threshold:
            self.alarm = False
            state = MonitorState(self.step, d, "ok", self.threshold)
            if self.on_clear:
                self.on_clear(state)
            return state
        return MonitorState(self.step, d, "alarm" if self.alarm else "ok", self.threshold)

    def reset(self) -> None:
        self._fifo.clear()
        self._sorted.clear()
        self.alarm = False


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
    """Monitor the policy's TD errors (Algorithm 2 form, online critic, bootstrap with `actor`)
    and apply `fallback`'s action instead of the proposed one while the monitor is in alarm. info gains
    `monitor_w1`, `monitor_status` and `controller` ("policy" | "fallback")."""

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
