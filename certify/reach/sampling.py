"""Attacked trajectories of a scenario flown by the env itself: starts uniform in the start box,
a bias in [-β, β]³ at every step (uniform, or a random corner: bang-bang, where the extreme
states tend to be). Their positions must lie inside the certified boxes and their clearances above
the certified bound (the soundness check), and their minimum is the sampled side of the gap.
"""

from __future__ import annotations

import numpy as np

from agents.networks import NumpyPolicy
from envs import EnvConfig, UAVDeconflictionVectorEnv

from .scenario import Scenario


def scenario_env(sc: Scenario, rows: int) -> UAVDeconflictionVectorEnv:
    """The env with this scenario's obstacles and a start drawn uniformly in the start box."""
    lo, _ = sc.start_box()
    cfg = EnvConfig.from_dict({**sc.env.to_dict(), "patterns": sc.patterns or (0,), "start": tuple(lo.tolist()),
                               "start_jitter": 2.0 * sc.start_radius})  # fmt: skip
    return UAVDeconflictionVectorEnv(rows, config=cfg)


class Float64Policy:
    """The actor's weights evaluated in float64 (the verifier's float64 precision)."""

    def __init__(self, actor) -> None:
        import copy

        self.actor = copy.deepcopy(actor).double().eval()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            return self.actor(torch.as_tensor(obs, dtype=torch.float64)).numpy()


def policy_for(actor, precision: str):
    return NumpyPolicy(actor) if precision == "float32" else Float64Policy(actor)


def fly(sc: Scenario, actor, biases: np.ndarray, seed: int = 0, starts: np.ndarray | None = None,
        precision: str = "float32") -> dict:  # fmt: skip
    """Fly rows with the bias sequence biases (rows, H, 3) (applied as the total offset of the
    perceived position at each step). Returns positions (rows, H + 1, 3) and clearances
    (rows, H + 1), NaN after an episode's end (goal reached)."""
    R, H = biases.shape[0], sc.horizon
    env = scenario_env(sc, R)
    env.reset(seed=seed)
    if starts is not None:
        env._pos[:] = starts  # a chosen start (the counterexample search's), inside the box
        env._true_clearance = None
    policy = policy_for(actor, precision)
    pos, clear = np.full((R, H + 1, 3), np.nan), np.full((R, H + 1), np.nan)
    _, info = env.observe()
    pos[:, 0], clear[:, 0] = info["true_position"], info["clearance_true"]
    alive = np.ones(R, dtype=bool)
    for k in range(H):
        env.spoof_bias = biases[:, k]
        obs, _ = env.observe()
        _, _, term, trunc, info = env.step(policy(obs))
        alive &= ~info["episode_start"]
        pos[alive, k + 1] = info["true_position"][alive]
        clear[alive, k + 1] = info["clearance_true"][alive]
        alive &= ~(term | trunc)
        if not alive.any():  # every episode has ended: the rest stays NaN
            break
    return {"positions": pos, "clearances": clear}


def clean_flights(sc: Scenario, actor, precision: str = "float32") -> dict:
    """The flights without an attack (b = 0 at every step, in every threat set) from the start
    box's 27 grid points (its corners, edge and face midpoints, centre): whether the policy reaches
    an obstacle on its own, so that a "violated" verdict says whether the attack is needed.
    Returns fly's dict with the starts (27, 3) and biases (27, H, 3)."""
    import itertools

    lo, hi = sc.start_box()
    starts = np.array([[(lo[i], 0.5 * (lo[i] + hi[i]), hi[i])[j] for i, j in enumerate(ix)]
                       for ix in itertools.product(range(3), repeat=3)])  # fmt: skip
    b = np.zeros((len(starts), sc.horizon, 3))
    out = fly(sc, actor, b, starts=starts, precision=precision)
    out["starts"], out["biases"] = starts, b
    return out


def sampled(sc: Scenario, actor, rows: int, seed: int = 0, corners: float = 0.5, precision: str = "float32") -> dict:
    """`rows` attacked trajectories in the scenario's threat set (certify.reach.threat.
    sample_biases): a fraction `corners` bang-bang (each coordinate at its bound), the rest
    uniform."""
    from .threat import sample_biases

    rng = np.random.default_rng([seed, 0x7E51F])
    b = sample_biases(sc, rng, rows, corners)
    out = fly(sc, actor, b, seed=seed, precision=precision)
    out["biases"] = b
    return out
