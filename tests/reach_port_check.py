"""The torch port of the closed-loop step (certify.reach.step_torch) against the env, flown side by
side under random biases: positions and true clearances equal to 1e-9 at every step."""

from __future__ import annotations

import numpy as np
import torch

from agents.networks import NumpyPolicy


def assert_port_follows_env(sc, env, actor, steps: int, seed: int, beta: float) -> None:
    """env: a reset UAVDeconflictionVectorEnv holding sc's obstacles; each step draws a bias
    uniform in [-beta, beta]³ per row and steps both."""
    from certify.reach import step_torch as st

    policy, rng, n = NumpyPolicy(actor), np.random.default_rng(seed), env.num_envs
    pos, prev = torch.as_tensor(env.true_position), torch.zeros(n, 3, dtype=torch.float64)
    with torch.no_grad():
        for k in range(steps):
            b = rng.uniform(-beta, beta, (n, 3))
            env.spoof_bias = b
            env.step(policy(env.observe()[0]))
            pos, prev = st.closed_loop_step(pos, prev, k > 0, torch.as_tensor(b), actor, sc, k)
            np.testing.assert_allclose(pos.numpy(), env.true_position, atol=1e-9, rtol=0)
            np.testing.assert_allclose(st.clearance(pos, sc, k + 1).numpy(), env.observe()[1]["clearance_true"],
                                       atol=1e-9, rtol=0)  # fmt: skip
