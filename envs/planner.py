"""The classic IFDS planner with fixed parameters, as a policy: the baseline and the safe fallback."""

from __future__ import annotations

import numpy as np

from .config import EnvConfig
from .uav_env import params_to_action


class IFDSPlanner:
    """Fixed (ρ0, σ0, θ): maps any observation (obs_dim,) or (B, obs_dim) to the action in [-1, 1]^3.

    The untrained planner of the paper's baselines: (ρ0, σ0, θ) = (1, 1.5, 1.5) by default.
    """

    def __init__(self, rho0: float = 1.0, sigma0: float = 1.5, theta: float = 1.5, config: EnvConfig | None = None):
        cfg = config or EnvConfig()
        for name, v in (("rho0", rho0), ("sigma0", sigma0), ("theta", theta)):
            if not cfg.action_low <= v <= cfg.action_high:
                raise ValueError(f"IFDSPlanner.{name}={v!r} lies outside [{cfg.action_low}, {cfg.action_high}]")
        self.params = (float(rho0), float(sigma0), float(theta))
        self.action = np.array([params_to_action(v, cfg) for v in self.params])

    def __call__(self, obs) -> np.ndarray:
        obs = np.asarray(obs)
        if obs.ndim == 1:
            return self.action.copy()
        return np.broadcast_to(self.action, (obs.shape[0], 3)).copy()

    predict = __call__
