"""The counterexample search beside the verifier: bias sequences (and a start in the box) that
drive the true clearance down, by gradient through the torch port of the closed-loop step
(certify.reach.step_torch), several restarts at once; the best are replayed in the env itself,
whose clearance is the one reported (the port only guides the search).

Parametrisation: start = centre + r·tanh(u), the biases from w by certify.reach.threat.
torch_biases (b_k = β·tanh(w_k) for every sequence; a clamped walk under a rate cap; plus w·tanh
of three more channels for a wander: inside the threat set by construction); loss = a soft minimum over steps of the clearance (temperature τ), Adam.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from .sampling import fly
from .scenario import Scenario
from .step_torch import clearance, closed_loop_step
from .threat import bias_channels, torch_biases


@dataclass(frozen=True)
class SearchConfig:
    restarts: int = 32
    iterations: int = 80
    lr: float = 0.2
    temperature: float = 0.05
    seed: int = 0


def _actor(actor, precision: str):
    if precision == "float32":
        return actor  # closed_loop_step casts to float32 as the env's NumpyPolicy does
    a64 = copy.deepcopy(actor).double()
    return lambda x: a64(x.double())


def attacked_port(sc: Scenario, net, u: torch.Tensor, w: torch.Tensor, steps: int):
    """The torch port flown from start = centre + r·tanh(u) (R, 3) under the biases
    torch_biases(w) (w: (R, ≥ steps, bias_channels(sc))): yields (k, true position, displacement)
    for k = 0..steps (at 0: the start, zero), (R, 3) each, differentiable in u and w."""
    pos = torch.as_tensor(np.asarray(sc.start, dtype=np.float64)) + sc.start_radius * torch.tanh(u)
    bias = torch_biases(sc, w)
    prev = torch.zeros(u.shape[0], 3, dtype=torch.float64)
    yield 0, pos, prev
    for k in range(steps):
        pos, prev = closed_loop_step(pos, prev, k > 0, bias[:, k], net, sc, k)
        yield k + 1, pos, prev


def search(sc: Scenario, actor, cfg: SearchConfig = SearchConfig(), precision: str = "float32") -> dict:
    """Returns the replayed best attack: its bias sequence (H, 3), start (3,), the env's
    clearance per step (H + 1,) and its minimum, and the per-restart minima (env)."""
    if sc.pattern is None:
        raise ValueError("no obstacle: nothing to search for")
    H, R = sc.horizon, cfg.restarts
    with torch.random.fork_rng():
        torch.manual_seed(cfg.seed)
        u = (torch.randn(R, 3, dtype=torch.float64) * 0.5).requires_grad_(True)
        w = (torch.randn(R, H, bias_channels(sc), dtype=torch.float64) * 0.5).requires_grad_(True)
    net = _actor(actor, precision)
    centre = torch.as_tensor(np.asarray(sc.start, dtype=np.float64))
    opt = torch.optim.Adam([u, w], lr=cfg.lr)
    goal = torch.as_tensor(np.asarray(sc.env.goal, dtype=np.float64))
    for _ in range(cfg.iterations):
        flown = list(attacked_port(sc, net, u, w, H))
        c = torch.stack([clearance(pos, sc, k) for k, pos, _ in flown], 1)  # (R, H + 1)
        # the env ends an episode at the goal: the port flies on, so its steps after it are not
        # the episode's (and near the goal's singularity not meaningful) and do not count
        arrived = torch.stack([torch.linalg.vector_norm(pos - goal, dim=1) <= sc.env.goal_radius for _, pos, _ in flown], 1)
        after = torch.cumsum(arrived.to(torch.int64), dim=1) - arrived.to(torch.int64) > 0
        c = torch.where(after, torch.full_like(c, 1e6), c)
        soft = -cfg.temperature * torch.logsumexp(-c / cfg.temperature, dim=1)
        loss = soft.sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        starts = (centre + sc.start_radius * torch.tanh(u)).numpy()
        biases = torch_biases(sc, w).numpy()
    env = fly(sc, actor, biases, starts=starts, precision=precision)
    minima = np.nanmin(env["clearances"], axis=1)
    best = int(np.argmin(minima))
    return {"start": starts[best], "biases": biases[best], "clearances": env["clearances"][best],
            "positions": env["positions"][best], "min_clearance": float(minima[best]),
            "step": int(np.nanargmin(env["clearances"][best])), "restart_minima": minima}  # fmt: skip
