"""TD errors on collected episodes, and the sound TD-telescoping bound of ../shared/DESIGN.md.

For the executed deterministic policy μ and critic Q, V(Φ) = Q(Φ, μ(Φ)) and, with ONE critic for
both terms (no target network), truncation treated as terminal:
    δ_t = r_t + γ (1 - d_t) V(Φ_{t+1}) - V(Φ_t),      Σ_{t<T} γ^t r_t = V(Φ_0) + Σ_{t<T} γ^t δ_t
exactly (tests: 1e-5 on real rollouts). With δ_t := 0 for t >= T and the discount-weighted TD
occupancy ρ (t drawn with probability γ^t / Z_H, Z_H = Σ_{t<H} γ^t), for conditions A and K:
    |E_A G - E_K G| <= |E_A V(Φ_0) - E_K V(Φ_0)| + Z_H · |E_ρA δ - E_ρK δ|
                    <= |ΔV_0| + Z_H · W1(ρ_A, ρ_K)
No Lipschitz assumption. On the empirical distributions of the collected episodes both steps are
exact (an identity, then |E_P f - E_Q f| <= W1 for 1-Lipschitz f); the population statement adds
the betting slack of each sample mean (certify.bounds.certificate, `telescoping_population`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from agents.td import mixture_actor, td_errors
from certify.runner.collect import Episodes
from certify.stats.wasserstein import w1


@torch.no_grad()
def values(critic, actor, obs: np.ndarray) -> np.ndarray:
    """V(Φ) = Q(Φ, μ(Φ)) in float64 (the networks run in float32)."""
    x = torch.as_tensor(obs, dtype=torch.float32)
    return critic(x, actor(x)).double().numpy()


@dataclass
class TelescopingTD:
    deltas: list[np.ndarray]  # per episode, (T_i,)
    v0: np.ndarray  # (n,)
    returns: np.ndarray  # (n,) discounted


def telescoping_td(ep: Episodes, critic, actor, gamma: float) -> TelescopingTD:
    deltas, v0 = [], []
    for o, r in zip(ep.obs, ep.rew, strict=True):
        v = values(critic, actor, o)  # (T + 1,)
        T = len(r)
        d = np.zeros(T)
        d[-1] = 1.0  # the episode's end, reached goal or budget, is terminal here
        deltas.append(r + gamma * (1.0 - d) * v[1:] - v[:-1])
        v0.append(v[0])
    return TelescopingTD(deltas, np.array(v0), ep.discounted_returns(gamma))


def occupancy(deltas: list[np.ndarray], gamma: float, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Atoms and weights of ρ: each episode has mass 1/n spread as γ^t / Z_H over t < H, the
    mass of t >= T_i sitting on δ = 0."""
    n = len(deltas)
    z_h = (1.0 - gamma**horizon) / (1.0 - gamma)
    vals, wts = [], []
    for d in deltas:
        T = len(d)
        w = gamma ** np.arange(T) / (n * z_h)
        vals.append(d)
        wts.append(w)
        tail = (gamma**T - gamma**horizon) / (1.0 - gamma) / (n * z_h)
        if tail > 0:
            vals.append(np.zeros(1))
            wts.append(np.array([tail]))
    return np.concatenate(vals), np.concatenate(wts)


def discount_mass(gamma: float, horizon: int) -> float:
    return (1.0 - gamma**horizon) / (1.0 - gamma)


def telescoping_bound(a: TelescopingTD, k: TelescopingTD, gamma: float, horizon: int) -> dict:
    va, wa = occupancy(a.deltas, gamma, horizon)
    vk, wk = occupancy(k.deltas, gamma, horizon)
    z_h = discount_mass(gamma, horizon)
    dv0 = abs(float(a.v0.mean() - k.v0.mean()))
    mean_gap = abs(float(np.sum(va * wa) - np.sum(vk * wk)))
    w = w1(va, vk, wa, wk)
    return {
        "delta_v0": dv0,
        "z_h": z_h,
        "td_mean_gap": mean_gap,
        "w1_occupancy": w,
        "bound_mean_form": dv0 + z_h * mean_gap,
        "bound": dv0 + z_h * w,
    }


def td_form(bundle) -> tuple:
    """(bootstrap actor, γ) of the policy's TD errors: the one place that defines them, used by
    the report's samples (`paper_td`) and by the runtime monitor alike."""
    nxt = mixture_actor(bundle.actor, bundle.modules.get("adversary"), bundle.meta.get("alpha"))
    return nxt, float((bundle.meta.get("algo_config") or {}).get("gamma", 0.99))


def paper_td(ep: Episodes, bundle, gamma: float) -> np.ndarray:
    """TD errors of Algorithm 2 (signed; online networks: checkpoints keep no target networks;
    the bootstrap action is the agent/adversary mixture for action-robust policies)."""
    tr = ep.transitions()
    batch = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in tr.items()}
    nxt, _ = td_form(bundle)
    with torch.no_grad():
        return td_errors(bundle.critic, bundle.critic, nxt, batch, gamma).double().numpy()
