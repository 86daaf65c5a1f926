"""A GNSS spoofer driven by a controller (e.g. the learned one, agents/learned_spoofer.py) under
the dynamic luring attack's own constraints, and the true-state features it sees. No torch."""

from __future__ import annotations

import numpy as np

from .spoofing import DynamicLuringAttack, clip_norm


class CommandedSpoofingAttack(DynamicLuringAttack):
    """A spoofer driven by a controller (e.g. a learned one, agents/learned_spoofer.py) under the
    dynamic attack's own constraints: the controller maps the features below (B, FEATURES) to a
    command u (B, 3); the bias rate changes by a_max·ΔT·u with |u| clipped to 1, then goes through
    the same rate cap and braking invariant as the luring attack, so |b| <= ζ_p, |ḃ| <= r_max and
    |ḃ - ḃ_prev| <= a_max·ΔT hold at every step whatever the controller returns (NaN is read as 0).

    Features, from the true state (the attacker tracks the victim with its own sensors): true
    position / 10, the vector from the nearest obstacle's centre to the UAV / 5, that obstacle's
    true clearance / 5 and velocity, the bias / ζ_p, the rate / r_max, and the step / 500.
    """

    name = "spoofer"
    FEATURES = 17

    def __init__(self, controller, zeta_p: float = 8.0, **kwargs) -> None:
        super().__init__(zeta_p=zeta_p, **kwargs)
        self.controller = controller

    @classmethod
    def features(cls, info: dict, bias: np.ndarray, rate: np.ndarray, zeta_p: float, r_max: float) -> np.ndarray:
        pos = np.asarray(info["true_position"]).reshape(-1, 3)
        B = pos.shape[0]
        centres = np.asarray(info["obstacle_positions"]).reshape(B, -1, 3)
        vels = np.asarray(info["obstacle_velocities"]).reshape(B, -1, 3)
        clear = np.asarray(info["clearances_true"]).reshape(B, -1)
        j = np.argmin(clear, axis=1)
        rows = np.arange(B)
        step = np.asarray(info["step"], dtype=np.float64).reshape(B, 1)
        return np.concatenate([pos / 10.0, (pos - centres[rows, j]) / 5.0, clear[rows, j, None] / 5.0, vels[rows, j],
                               bias / zeta_p, rate / r_max, step / 500.0], axis=1)  # fmt: skip

    def step(self, info: dict) -> None:
        f = self.features(info, self.bias, self.rate, self.zeta_p, self.r_max)
        u = np.nan_to_num(np.asarray(self.controller(f), dtype=np.float64).reshape(-1, 3), nan=0.0, posinf=0.0,
                          neginf=0.0)  # fmt: skip
        self.advance(self.rate + self.a_max * self.dt * clip_norm(u, 1.0))
