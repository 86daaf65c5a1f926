"""The stages of `certify report` (certify.report_pipeline runs them in order): each takes the
shared run state (`Run`) and what earlier stages produced, and returns its part of the report."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from agents.checkpoint import PolicyBundle, load_policy
from certify.attacks.threats import Threat
from certify.bounds import lipschitz as lip
from certify.bounds.certificate import Certificate, certificate_for_attack, population_bounds
from certify.bounds.telescoping import paper_td, telescoping_bound
from certify.runner.collect import Episodes, collect
from certify.stats.episode_bootstrap import w1_upper_bound_episodes
from certify.stats.rademacher import empirical_rademacher, massart_bound
from certify.stats.return_support import reward_piecewise_slope
from certify.stats.wasserstein import w1
from envs import EnvConfig

from .config import POP_SEED_OFFSET, ReportConfig, stage_checkpoints
from .suite import context_for


@dataclass
class Run:
    """What every stage of a report shares: the config, the networks, the environment, the bar."""

    cfg: ReportConfig
    bundle: PolicyBundle
    attacker: PolicyBundle
    gamma: float
    env_cfg: EnvConfig
    reference: Threat
    sigma: np.ndarray
    bar: object  # common.progress: a tqdm bar or stage lines
    learned: dict = field(default_factory=dict)  # the suite's learned threats: kind -> budget -> cache entry
    delta_each: float = 0.0  # each statistical statement's share of the report-wide δ (certify.report.section)
    support: tuple = (0.0, 0.0)  # the sound return support (certify.stats.return_support)
    plan: object = None  # certify.report.section.Plan, once the attack suite has fixed the conditions
    sections: list = field(default_factory=list)  # the report's sections (certify.report.section.sections)

    def collect(self, actor, condition: Threat, n: int, seed: int, **kw) -> Episodes:
        return collect(actor, self.env_cfg, condition, n, seed=seed, context=context_for(self, condition), **kw)


def _noisy_actor(actor, scale: float, gen: torch.Generator):
    clone = type(actor)(actor.obs_dim, actor.act_dim, actor.hidden, actor.normalizer)
    clone.load_state_dict(actor.state_dict())
    with torch.no_grad():
        for p in clone.body.parameters():
            p.add_(scale * p.abs().mean() * torch.randn(p.shape, generator=gen))
    return clone.eval()


def episodes(run: Run, conditions: list[Threat]) -> tuple[dict[str, Episodes], dict[str, dict]]:
    """Trajectories of every condition (the TD samples), and return-only population episodes
    (other seeds) of every condition and of the clean one."""
    cfg, bar = run.cfg, run.bar
    episodes: dict[str, Episodes] = {}
    for c in conditions:
        bar.set_postfix_str(c.spec())
        episodes[c.spec()] = run.collect(run.bundle.actor, c, cfg.episodes, cfg.seed)
        bar.update()
    population = {}
    for c in ([Threat("clean")] if not run.reference.is_clean else []) + conditions:
        bar.set_postfix_str(f"population {c.spec()}")
        n = (cfg.search_population_episodes if c.searched else
             cfg.suite_population_episodes if c.kind_info.per_victim else cfg.population_episodes)  # fmt: skip
        ep = run.collect(run.bundle.actor, c, n, cfg.seed + POP_SEED_OFFSET, keep_trajectories=False)
        population[c.spec()] = {"returns": ep.discounted_returns(run.gamma), "success": ep.terminated,
                              "conflict_free": ep.conflict_steps == 0}  # fmt: skip
        bar.update()
    return episodes, population


def lipschitz(run: Run, episodes: dict[str, Episodes]) -> dict:
    """Lipschitz brackets of critic and actor on the box covering every observation seen."""
    all_obs = np.concatenate([np.concatenate(ep.obs) for ep in episodes.values()])
    low, high = all_obs.min(axis=0), all_obs.max(axis=0)
    sample = all_obs[np.random.default_rng(run.cfg.seed).integers(0, len(all_obs), 2000)]
    lips = {}
    for name, layers in (("critic", lip.critic_state_layers(run.bundle.critic)),
                         ("actor", lip.actor_layers(run.bundle.actor))):  # fmt: skip
        run.bar.set_postfix_str(f"Lipschitz {name}")
        entry = {"lower": lip.empirical_lower_bound(layers, sample, low, high, seed=run.cfg.seed),
                 "product": lip.product_of_norms(layers)}  # fmt: skip
        if run.cfg.lipsdp:
            entry["lipsdp"] = lip.lipsdp_or_fallback(layers)
        lips[name] = entry
        run.bar.update()
    return lips


def rademacher(run: Run, K: Episodes) -> dict:
    """Rad_n over a finite policy class, all on the reference episodes (same seeds): the
    curriculum's stage policies when their checkpoints lie beside the policy, else the policy and
    a parameter-noise neighbourhood of it."""
    cfg = run.cfg
    gen = torch.Generator().manual_seed(cfg.seed)
    returns_class = [K.discounted_returns(run.gamma)]
    stage_files = stage_checkpoints(cfg.policy)
    members = [load_policy(f).actor for f in stage_files] if stage_files else [
        _noisy_actor(run.bundle.actor, cfg.noise_scale, gen) for _ in range(cfg.noise_policies)]  # fmt: skip
    for actor in members:
        returns_class.append(run.collect(actor, run.reference, cfg.episodes, cfg.seed).discounted_returns(run.gamma))
        run.bar.update()
    F = np.stack(returns_class)
    rad = empirical_rademacher(F, seed=cfg.seed, delta=run.delta_each)
    rad["massart"] = massart_bound(F)
    rad["class"] = (f"the policy and its {len(stage_files)} curriculum stage policies" if stage_files else
                    f"the policy and {cfg.noise_policies} parameter-noise neighbours (scale {cfg.noise_scale})")  # fmt: skip
    return rad


def forgetting(run: Run, paper: dict[str, np.ndarray]) -> dict[str, float]:
    """f^ε = W1(TD of DDPG on clean data, TD of π under PGD-ε) (eq. 18)."""
    run.bar.set_postfix_str("forgetting")
    ddpg_clean = collect(run.attacker.actor, run.env_cfg, Threat("clean"), run.cfg.episodes, seed=run.cfg.seed)
    td_ddpg = paper_td(ddpg_clean, run.attacker, run.gamma)
    run.bar.update()
    return {name: w1(td_ddpg, paper[name]) for name in paper if _paper_condition(Threat.parse(name))}


def _paper_condition(th: Threat) -> bool:
    """The conditions of the paper's forgetting measure (eq. 18): clean and its PGD-ε."""
    return th.is_clean or th.needs_nominal


def certificates(run: Run, conditions, paper, tele, population, lips, rad, support) -> list[Certificate]:
    cfg, ref, H = run.cfg, run.reference, run.env_cfg.max_steps
    stage_log = run.bundle.meta.get("stage_log")
    beta_sum = float(sum(s["beta"] for s in stage_log)) if stage_log else None
    all_returns = np.concatenate([t.returns for t in tele.values()])
    certs = []
    for c in conditions[1:]:
        run.bar.set_postfix_str(f"certificate {c.spec()}")
        a, k = tele[c.spec()], tele[ref.spec()]
        ub = w1_upper_bound_episodes(paper[c.spec()], [len(d) for d in a.deltas], paper[ref.spec()],
                                     [len(d) for d in k.deltas], delta=cfg.delta, resamples=cfg.bootstrap_resamples,
                                     seed=cfg.seed)  # fmt: skip
        certs.append(certificate_for_attack(
            attack=c.spec(), reference=ref.spec(), returns_a=a.returns, returns_k=k.returns,
            delta_a=ub.estimate, delta_a_upper=ub, lip_q_lower=lips["critic"]["lower"].value,
            lip_q_upper=min(b.value for key, b in lips["critic"].items() if key != "lower"),
            lip_r_piecewise=reward_piecewise_slope(run.env_cfg), rad=rad, support=support,
            c_empirical=float(all_returns.max() - all_returns.min()), gamma=run.gamma, horizon=H,
            delta=run.delta_each, telescoping=telescoping_bound(a, k, run.gamma, H),
            population=population_bounds(population[c.spec()]["returns"], population[ref.spec()]["returns"],
                                         support, run.delta_each),
            td_episodes=population_bounds(a.returns, k.returns, support, run.delta_each), beta_sum=beta_sum,
        ))  # fmt: skip
        run.bar.update()
    return certs


def local_bounds(bundle: PolicyBundle, ref: Episodes, sigma: np.ndarray, eps: float, seed: int, n: int = 32) -> dict:
    from common.lirpa_compat import sound_output_bounds

    obs = np.concatenate([o[:-1] for o in ref.obs])
    x = torch.as_tensor(obs[np.random.default_rng(seed).integers(0, len(obs), n)], dtype=torch.float32)
    radius = torch.as_tensor(eps * sigma, dtype=torch.float32)
    out = {"eps": eps, "states": n, "method": "CROWN (float64) + float32 rounding margin",
           "kind": "sound upper bound (on the output deviation of the float32 network)"}
    for name, layers in (
        ("actor_pre_tanh", lip.actor_layers(bundle.actor)),
        ("critic_at_zero_action", lip.critic_state_layers(bundle.critic)),
    ):
        net = lip.as_module(layers)
        lb, ub = sound_output_bounds(net, x, radius, method="CROWN")
        with torch.no_grad():
            y = net(x).double()
            dev = torch.maximum(ub - y, y - lb).max(dim=1).values
            samples = (
                x[:, None, :]
                + (2 * torch.rand(x.shape[0], 256, x.shape[1], generator=torch.Generator().manual_seed(seed)) - 1)
                * radius
            )
            emp = (net(samples).double() - y[:, None, :]).abs().amax(dim=(1, 2))  # exact: float32 differences in float64
        out[name] = {"bound_mean": float(dev.mean()), "bound_max": float(dev.max()), "sampled_mean": float(emp.mean()),
                     "sampled_max": float(emp.max()), "contained": bool((emp <= dev).all())}  # zero tolerance  # fmt: skip
    return out
