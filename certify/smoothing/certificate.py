"""Policy-smoothing certificates on the UAV task, per threat and budget (math: certify/smoothing/bounds.py).

Threats:
- `gnss`: a constant GNSS bias of norm <= β. Defence: one N(0, σ² I_3) offset per episode on the
  perceived position (envs/position_smoothing.py; faithful mode: navigation and policy).
- `gnss-seq`: every GNSS bias sequence, adaptive ones included, with ||b_t|| <= β at every step
  (the paper's threat set). Defence: a fresh N(0, σ² I_3) offset on the perceived position at
  reset and after every step (envs/position_smoothing.py, per_step; faithful mode: navigation and
  policy). Certified over the first T observations (certify/smoothing/truncation.py): their biases
  total at most B = β·sqrt(T) in ℓ2, and the discounted return is at least f_T (the rewards of the
  first T steps plus the sound floor of every later one), a function of those T steps alone; Kumar,
  Levine & Feizi (2022)'s adaptive bound at B/σ (certify/smoothing/bounds.py, as for `obs`) bounds
  E f_T <= E G. T is chosen with σ on pilots among HORIZONS and H = max_steps (T = H: the policy acts
  on at most H observations, reset and steps 1..H-1, so B = β·sqrt(H) and f_H = G). The receiver's
  own noise is left out.
- `obs`: per-step observation perturbations of total ℓ2 norm <= B over the episode, in the
  policy's normalised units (x / σ_norm). Defence: N(0, σ² I) per step on the normalised
  observation before the actor.
σ per budget: the rule of `smoothing.choose_sigma` on pilot episodes with other seeds. The
certificate uses fresh episodes; the attacks below only check it (a certified bound above an
attack's mean return, beyond that mean's sampling error, would be a bug).
Attacks run on both the smoothed and the plain policy: gnss, the constant bias along each of the
6 axis directions and one random direction per episode (the strongest of these 7); obs, the
transfer PGD with ℓ∞ radius B/sqrt(d·H) per step (which spends at most B in total), and the
smoothed attack: white-box PGD on the smoothed policy's expected action (agents.obs_attacks.
SmoothedCriticPGD: the victim's own critic, 8 noise draws per state) spending B in bursts near the
obstacle (agents.obs_attacks.BudgetedBurst: ℓ∞ radius B/sqrt(d·BURST_STEPS) per step while the
obstacle's centre is within BURST_TRIGGER, the total ℓ2 capped at B). gnss-seq adds two biases that
change every step: the causal MPC spoofer planning with the plain policy, and the same spoofer
planning against the smoothed pipeline (each plan scored over NOISE_DRAWS draws of the noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from agents.networks import NumpyPolicy
from certify.attacks.threats import Threat, ThreatContext
from certify.runner.collect import collect
from envs import EnvConfig
from envs.position_smoothing import PositionSmoothing
from envs.spoofing import FixedBiasAttack, VectorSpoofingWrapper
from envs.vector_env import UAVDeconflictionVectorEnv

from .bounds import (
    SIGMA_RATIOS,
    choose_sigma,
    grid_from_pilot,
    smoothed_probability_lower_bound,
    smoothed_return_lower_bound_grid,
)
from .truncation import tail_floor, truncated_returns

# exactly what each certificate covers. gnss: the smoothing noise is drawn once per episode, and
# the Neyman-Pearson argument needs the bias fixed before the draw; a bias that changes during the
# episode can infer the noise from the trajectory and is NOT covered
COVERS = {
    "gnss": "every constant GNSS bias of norm <= β, fixed for the whole episode before it starts (a bias that "
            "changes during the episode is not covered)",
    "obs": "every observation perturbation sequence of total ℓ2 norm <= B over the episode (normalised units), "
           "adaptive ones included",
    "gnss-seq": "every GNSS bias sequence with norm <= β at every step, adaptive ones included (time-varying: the "
                "paper's threat set), through the total ℓ2 norm <= β·sqrt(T) of its first T observations (T chosen "
                "on pilots with σ; the return after step T bounded below by its sound floor, whatever the bias then)",
}


PILOT_SEED_OFFSET = 7_000_003  # pilot episodes never share a seed with the certificate's
DIRECTIONS = np.vstack([np.eye(3), -np.eye(3)])
BURST_STEPS = 20  # the smoothed attack's budget, if spent evenly, lasts this many steps
HORIZONS = (100, 150, 200, 300)  # gnss-seq: the truncation steps T tried besides the step limit H
NOISE_DRAWS = 4  # the noise-aware MPC spoofer's draws of the smoothing noise per plan
BURST_TRIGGER = 4.0  # ... and it attacks while the nearest obstacle's centre is this close (units)


class SmoothedPolicy:
    """obs (E, d) -> actions: the actor on obs + σ·σ_norm·ξ, ξ ~ N(0, I) per row and step."""

    def __init__(self, actor: torch.nn.Module, norm_std: np.ndarray, sigma: float, seed: int) -> None:
        self.policy = NumpyPolicy(actor)
        self.scale = sigma * np.asarray(norm_std, dtype=np.float64)
        self.rng = np.random.default_rng([seed, 0x5300])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.policy(obs + self.scale * self.rng.standard_normal(obs.shape))


@dataclass
class SmoothingSetup:
    actor: torch.nn.Module
    norm_std: np.ndarray
    env_config: EnvConfig
    gamma: float
    support: tuple[float, float]
    nominal: object | None  # the transfer PGD's model (a PolicyBundle: actor, critic, normalizer)
    episodes: int = 4000
    pilot_episodes: int = 500
    attack_episodes: int = 300
    delta: float = 0.05
    seed: int = 0
    critic: torch.nn.Module | None = None  # the victim's own: the smoothed attack's (None: that attack is skipped)


@dataclass(frozen=True)
class AdaptiveBias:
    """A gnss-seq row's attack whose bias changes every step from what it has seen: the causal MPC
    spoofer (certify.attacks.mpc_spoofer) at norm `beta`; with noise_draws K > 0 it plans against
    the smoothed pipeline, each plan scored by its mean over K draws of the smoothing noise (its own
    draws: it cannot know the victim's), and against the plain policy (no noise) it is the
    noise-blind spoofer, AdaptiveBias(beta)."""

    beta: float
    noise_draws: int = 0

    def flown_on(self, smoothed: bool) -> AdaptiveBias:
        return self if smoothed else AdaptiveBias(self.beta)


def _smoothed_attack(s: SmoothingSetup, sigma: float, budget: float, seed: int):
    """env -> the env under the smoothed attack with total ℓ2 budget `budget` (normalised units)."""
    from types import SimpleNamespace

    from agents.obs_attacks import BudgetedBurst, SmoothedCriticPGD

    victim = SimpleNamespace(actor=s.actor, critic=s.critic, normalizer=s.actor.normalizer)
    radius = budget / math.sqrt(len(s.norm_std) * BURST_STEPS)
    attack = SmoothedCriticPGD(radius, sigma * np.asarray(s.norm_std, dtype=np.float64))
    return lambda env: BudgetedBurst(env, attack, victim, budget, BURST_TRIGGER, seed=seed + 0x5A)


def _returns(s: SmoothingSetup, threat: str, sigma: float, n: int, seed: int, attack=None, smoothed=True):
    """Returns, reached-goal and conflict-free flags of n episodes; `attack`: a bias vector /
    'random' magnitude (gnss) or a PGD radius (obs)."""
    ep = _episodes(s, threat, sigma, n, seed, attack, smoothed)
    return ep.discounted_returns(s.gamma), ep.terminated, ep.conflict_steps == 0


def _episodes(s: SmoothingSetup, threat: str, sigma: float, n: int, seed: int, attack=None, smoothed=True):
    """The n episodes of _returns (certify.runner.collect.Episodes: per-step rewards kept)."""
    cond, env, policy = Threat("clean"), None, None
    if threat in ("gnss", "gnss-seq"):
        inner, base = None, UAVDeconflictionVectorEnv(n, config=s.env_config)
        if isinstance(attack, AdaptiveBias):  # the causal spoofer, norm <= β at every step, planning with
            from agents.networks import NumpyPolicy  # the plain policy (it does not know the smoothing noise)
            from certify.attacks.mpc_spoofer import MPCConfig, MPCSpoofer

            aware = smoothed and attack.noise_draws > 0
            mpc = MPCConfig(seed=seed, noise_sigma=sigma if aware else 0.0, noise_draws=max(1, attack.noise_draws))
            inner = MPCSpoofer(base, NumpyPolicy(s.actor), attack.beta, cfg=mpc)
        elif attack is not None:
            vec, mag = attack
            inner = FixedBiasAttack(bias=vec) if vec is not None else FixedBiasAttack(magnitude=mag)
        env = VectorSpoofingWrapper(base, PositionSmoothing(sigma if smoothed else 0.0, inner,
                                                            per_step=threat == "gnss-seq"))  # fmt: skip
    else:
        if smoothed:
            policy = SmoothedPolicy(s.actor, s.norm_std, sigma, seed)
        if isinstance(attack, tuple):  # ("smoothed", budget): the attack on the smoothed policy itself
            env = _smoothed_attack(s, sigma, attack[1], seed)(UAVDeconflictionVectorEnv(n, config=s.env_config))
        elif attack is not None:
            cond = Threat("pgd", attack)
    return collect(s.actor, s.env_config, cond, n, seed=seed, policy=policy, keep_trajectories=False,
                   context=ThreatContext(nominal=s.nominal), env=env)  # fmt: skip


def _attacks(threat: str, budget: float, s: SmoothingSetup):
    if threat in ("gnss", "gnss-seq"):  # constant biases of norm β: in both sets
        out = [(f"bias ({', '.join(f'{v + 0.0:g}' for v in budget * d)})", (budget * d, None)) for d in DIRECTIONS] + [
            (f"bias {budget:g}, random direction", (None, budget))]  # fmt: skip
        if threat == "gnss-seq":  # a bias that changes every step, adaptively: in the sequence set only
            out.append((f"MPC spoofer (causal, norm <= {budget:g} at every step, re-planned every 10 steps)",
                        AdaptiveBias(budget)))  # fmt: skip
            out.append((f"noise-aware MPC spoofer (as above, each plan scored over {NOISE_DRAWS} draws of the "
                        "smoothing noise; on the plain policy the one above)", AdaptiveBias(budget, NOISE_DRAWS)))
        return out
    d, H = len(s.norm_std), s.env_config.max_steps
    r = budget / math.sqrt(d * H)
    out = [(f"transfer PGD, l_inf {r:.3g} per step", r)]
    if s.critic is not None:
        out.append((f"smoothed attack (white-box PGD on the expected action, l2 {budget:g} in bursts near the obstacle)",
                     ("smoothed", budget)))  # fmt: skip
    return out


def _sequence_smoothing(s: SmoothingSetup, budget: float) -> tuple[int, float, np.ndarray, dict]:
    """gnss-seq: the truncation step T and σ chosen together on pilot episodes (the highest pilot
    bound; ties to the longer T, then the smaller σ), and the threshold grid from the chosen pilot.
    σ candidates: β·sqrt(T)/r for r in SIGMA_RATIOS at the shortest T and at H; every T in
    HORIZONS (and H) is scored on every σ's pilot flights (f_T needs no flight of its own)."""
    lo, hi = s.support
    H = s.env_config.max_steps
    horizons = sorted({T for T in HORIZONS if T < H} | {H})
    sigmas = sorted({budget * math.sqrt(T) / r for T in (horizons[0], H) for r in SIGMA_RATIOS})
    pilot, best = {}, None
    for sigma in sigmas:
        ep = _episodes(s, "gnss-seq", sigma, s.pilot_episodes, s.seed + PILOT_SEED_OFFSET)
        for T in horizons:
            f, _ = truncated_returns(ep.rew, s.gamma, T, tail_floor(s.env_config, s.gamma, T))
            grid = grid_from_pilot(f)
            v = smoothed_return_lower_bound_grid(f, lo, hi, budget * math.sqrt(T) / sigma, s.delta / 3, grid)
            pilot[f"T={T},sigma={sigma:.6g}"] = v
            if best is None or (v, T, -sigma) > best[0]:
                best = ((v, T, -sigma), T, sigma, grid)
    return best[1], best[2], best[3], pilot


def certify_budget(s: SmoothingSetup, threat: str, budget: float) -> dict:
    """One row of the smoothing table: σ chosen on pilots, the certificate, and the attacks."""
    lo, hi = s.support
    T = None
    if threat == "gnss-seq":  # certified over the first T observations (certify/smoothing/truncation.py)
        T, sigma, grid, pilot = _sequence_smoothing(s, budget)
        total = budget * math.sqrt(T)
        ep = _episodes(s, threat, sigma, s.episodes, s.seed)
        g_full = ep.discounted_returns(s.gamma)
        g, ended = truncated_returns(ep.rew, s.gamma, T, tail_floor(s.env_config, s.gamma, T))
        goal, safe = ep.terminated & ended, (ep.conflict_steps == 0) & ended  # events decided by step T
    else:  # a total ℓ2 budget over the whole episode: B itself (gnss: a constant bias of norm B)
        total = budget
        bound_at, pilot_returns = {}, {}
        for r in SIGMA_RATIOS:
            g, _, _ = _returns(s, threat, total / r, s.pilot_episodes, s.seed + PILOT_SEED_OFFSET)
            pilot_returns[total / r] = g
            bound_at[total / r] = smoothed_return_lower_bound_grid(g, lo, hi, r, s.delta / 3, grid_from_pilot(g))
        sigma = choose_sigma(bound_at)
        pilot = {f"{k:.6g}": v for k, v in bound_at.items()}
        grid = grid_from_pilot(pilot_returns[sigma])  # fixed before the certificate's episodes are drawn
        g, goal, safe = _returns(s, threat, sigma, s.episodes, s.seed)
        g_full = g
    ratio = total / sigma
    n = g.size
    # three statements at delta/3 each: together they hold with probability >= 1 - delta
    d3 = s.delta / 3
    cert = smoothed_return_lower_bound_grid(g, lo, hi, ratio, d3, grid)
    rows, flown = [], {}  # flown: an adaptive attack's results by what it flies (one flight per distinct attack)
    for label, att in _attacks(threat, budget, s):
        row = {"attack": label}
        for key, smoothed in (("smoothed", True), ("plain", False)):
            as_flown = (att.flown_on(smoothed), smoothed) if isinstance(att, AdaptiveBias) else None
            if as_flown in flown:
                row[key] = dict(flown[as_flown])
                continue
            ga, goal_a, safe_a = _returns(s, threat, sigma, s.attack_episodes, s.seed + 1, att, smoothed)
            row[key] = {"mean_return": float(ga.mean()), "sem": float(ga.std(ddof=1) / math.sqrt(ga.size)),
                        "goal": float(goal_a.mean()), "conflict_free": float(safe_a.mean())}  # fmt: skip
            if as_flown is not None:
                flown[as_flown] = row[key]
        rows.append(row)
    strongest = min(rows, key=lambda r: r["smoothed"]["mean_return"])
    strongest_plain = min(rows, key=lambda r: r["plain"]["mean_return"])
    return {
        "threat": threat,
        "covers": COVERS[threat].replace("β", f"{budget:g}").replace("<= B", f"<= {budget:g}").replace(
            "first T", f"first {T}").replace("sqrt(T)", f"sqrt({T})"),
        "budget": budget,
        "horizon": T,
        "total_l2": total,
        "sigma": sigma,
        "ratio": ratio,
        "delta": s.delta,
        "episodes": n,
        "pilot": pilot,
        "thresholds": int(grid.size),
        "smoothed_clean_return": float(g_full.mean()),
        "smoothed_clean_certified_quantity": float(g.mean()),  # gnss-seq: f_T's mean (<= the return's); else the same
        "smoothed_return_lower_bound": cert,
        "smoothed_goal_probability_lower_bound": smoothed_probability_lower_bound(int(goal.sum()), n, ratio, d3),
        "smoothed_conflict_free_probability_lower_bound": smoothed_probability_lower_bound(int(safe.sum()), n, ratio,
                                                                                         d3),  # fmt: skip
        "attacks": rows,
        "strongest_on_smoothed": strongest,
        "strongest_on_plain": strongest_plain,
    }


def smoothing_certificates(s: SmoothingSetup, budgets: dict[str, list[float]], bar=None) -> list[dict]:
    out = []
    for threat, values in budgets.items():
        for b in values:
            if bar is not None:
                bar.set_postfix_str(f"smoothing {threat}:{b:g}")
            out.append(certify_budget(s, threat, b))
            if bar is not None:
                bar.update()
    return out
