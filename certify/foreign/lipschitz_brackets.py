"""Lipschitz brackets (ℓ2, in the raw observation) of a foreign policy's actor and critic.

Upper bounds rest on certify.bounds.lipschitz (product of spectral norms; LipSDP-Neuron, made sound),
which need every hidden activation slope-restricted in [0, 1] (ReLU, LeakyReLU, ELU, Tanh,
Sigmoid; not SiLU or GELU, whose slopes exceed 1): for another activation no upper bound is
given, and the report says so. VecNormalize's scaling is folded into the first layer (its clip
is 1-Lipschitz); the actor's tanh / Hardtanh head (1-Lipschitz) stays outside, and its unscale to
the action box multiplies the bound by max (high - low)/2. The lower bound is an ESTIMATE: the
largest quotient |f(x + h v) - f(x)| / h the module itself attains along its Jacobian's top
direction v, over visited states and random points of the box.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from certify.bounds.lipschitz import LipschitzBound, lipsdp_or_fallback, product_of_norms

SLOPE_01 = (nn.ReLU, nn.LeakyReLU, nn.ELU, nn.Tanh, nn.Sigmoid, nn.Identity)


def _linears(body: nn.Module) -> list[nn.Linear]:
    return [m for m in body.modules() if isinstance(m, nn.Linear)]


def _admissible(body: nn.Module) -> bool:
    acts = [m for m in body.modules() if not isinstance(m, nn.Linear | nn.Sequential | nn.Hardtanh)]
    return all(isinstance(a, SLOPE_01) for a in acts) and all(getattr(a, "alpha", 1.0) <= 1.0 for a in acts)


def _folded(lins: list[nn.Linear], std: np.ndarray, mean: np.ndarray, obs_dim: int, action=None):
    layers = [(m.weight.detach().double().numpy().copy(), m.bias.detach().double().numpy().copy()) for m in lins]
    w0, b0 = layers[0]
    ws, wa = w0[:, :obs_dim], w0[:, obs_dim:]
    b = b0 - ws @ (mean / std) + (wa @ action if action is not None and wa.size else 0.0)
    layers[0] = (ws / std, b)
    return layers


def lower_bound(f, data: np.ndarray, low: np.ndarray, high: np.ndarray, starts: int = 256, seed: int = 0,
                h: float = 1e-4) -> LipschitzBound:  # fmt: skip
    """max over points x of |f(x + h v) - f(x)|_2 / h, v the top right singular vector of f's
    Jacobian at x (an attained quotient: never above the true constant)."""
    rng = np.random.default_rng(seed)
    box = low + (high - low) * rng.random((starts, low.size))
    pts = np.concatenate([np.asarray(data, np.float64)[: 4 * starts], box])
    best = 0.0
    for x in torch.as_tensor(pts, dtype=torch.float64):
        jac = torch.autograd.functional.jacobian(lambda z: f(z[None].float()).double()[0].reshape(-1), x)
        if not torch.isfinite(jac).all() or jac.abs().max() == 0:
            continue
        v = torch.linalg.svd(jac.reshape(-1, x.numel()))[2][0]
        with torch.no_grad():
            q = float(torch.linalg.norm((f((x + h * v)[None].float()) - f(x[None].float())).double()) / h)
        best = max(best, q)
    return LipschitzBound(best, "lower bound (estimate)", "attained quotient along the Jacobian's top direction",
                          {"points": int(len(pts)), "h": h})  # fmt: skip


def brackets(policy, visited: np.ndarray, lipsdp: bool = True) -> dict:
    """{"actor": {...}, "critic": {...} or None}: each with `lower`, `product`, `lipsdp` (or a
    `no_upper_bound` reason)."""
    std = policy.normalizer.std.double().numpy()
    mean = policy.normalizer.mean.double().numpy()
    lo, hi = visited.min(axis=0), visited.max(axis=0)
    pad = 0.1 * np.maximum(hi - lo, 1e-3)
    out = {}
    scale = float(np.max((policy.high - policy.low) / 2.0)) if policy.actor.squash else 1.0
    a_low = lower_bound(policy.actor, visited, lo - pad, hi + pad)
    entry = {"lower": a_low.__dict__}
    if _admissible(policy.actor.body):
        layers = _folded(_linears(policy.actor.body), std, mean, policy.actor.obs_dim)
        entry["product"] = _scaled(product_of_norms(layers), scale)
        if lipsdp:
            entry["lipsdp"] = _scaled(lipsdp_or_fallback(layers), scale)
    else:
        entry["no_upper_bound"] = "an activation with slopes outside [0, 1]: no sound upper bound here"
    out["actor"] = entry
    if policy.critic is None:
        out["critic"] = None
        return out
    act0 = policy.act(visited[:1])[0]
    scaled0 = 2.0 * (act0 - policy.low) / (policy.high - policy.low) - 1.0
    q = lambda x: policy.critic(x, torch.as_tensor(act0, dtype=torch.float32).expand(x.shape[0], -1))[:, None]  # noqa: E731
    entry = {"lower": lower_bound(q, visited, lo - pad, hi + pad).__dict__,
             "action": act0.tolist()}  # fmt: skip
    if _admissible(policy.critic.q):
        layers = _folded(_linears(policy.critic.q), std, mean, policy.actor.obs_dim, scaled0)
        entry["product"] = _scaled(product_of_norms(layers), 1.0)  # the same for every fixed action
        if lipsdp:
            entry["lipsdp"] = _scaled(lipsdp_or_fallback(layers), 1.0)
    else:
        entry["no_upper_bound"] = "an activation with slopes outside [0, 1]: no sound upper bound here"
    out["critic"] = entry
    return out


def _scaled(b: LipschitzBound, scale: float) -> dict:
    return {"value": b.value * scale, "kind": b.kind, "method": b.method + (f" x {scale:g} (action box)" if scale != 1 else "")}
