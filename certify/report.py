"""`certify report`: estimate every quantity of Theorem 2 for a policy, certify each attack, and
write report.md, report.html, report.json, td_samples.npz and PNG figures.

The output folder follows common.outputs: checked before any work (never a user's folder, never
the policy's), built in a staging folder beside it and swapped in at the end, so a failed or
interrupted run leaves the previous report untouched and nothing half-written.
"""

from __future__ import annotations

import datetime as dt
import json
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from agents.checkpoint import PolicyBundle, load_policy
from common.outputs import StagedOutput
from common.progress import progress
from envs import EnvConfig
from envs.rollout import spread

from . import lipschitz as lip
from .certificate import Certificate, certificate_for_attack, population_bounds
from .collect import SUITE, Episodes, collect
from .episode_bootstrap import w1_upper_bound_episodes
from .rademacher import empirical_rademacher, massart_bound
from .report_figures import figures
from .report_model import Report
from .report_render import build_doc
from .report_sections import (
    label_delta_share,
    pgd_total_l2,
    population_summary,
    smoothing_terms,
    statement_count,
    union_statement,
)
from .report_suite import DEFAULT_BUDGETS as SUITE_BUDGETS
from .report_suite import attack_suite, strongest_conditions, wrapper_for
from .return_support import return_support, reward_piecewise_slope, reward_range
from .smoothing_cert import SmoothingSetup, smoothing_certificates
from .telescoping import paper_td, telescoping_bound, telescoping_td
from .threats import SUITE_DEFAULT, Threat
from .wasserstein import w1

POP_SEED_OFFSET = 3_000_017  # the return-only population episodes never share a seed with the TD episodes
DEFAULT_SMOOTHING = {"gnss": [0.25, 0.5, 1.0], "obs": [1.0, 4.0]}

SPOOF_MODES = {True: "faithful (the flow field runs on the spoofed position, as a spoofed receiver gives it)",
               False: "observation-only (the flow field uses the true position; spoofing moves only the observation)"}
DEFAULT_ATTACKS = "fixed:0.25,fixed:0.5,fixed:1,fixed:2,dynamic,pgd:1,pgd:2,pgd:3,pgd:4,pgd:5"


@dataclass
class ReportConfig:
    policy: Path
    attacker: Path
    attacks: list[Threat]
    episodes: int
    out: Path
    seed: int = 0
    delta: float = 0.05
    density: int = 4
    faithful: bool = True  # GNSS spoofing moves the flow field's position too (spoof_planner)
    noise_policies: int = 8
    noise_scale: float = 0.01
    lipsdp: bool = True
    progress: bool = True
    ledger_examples: int = 100
    population_episodes: int = 2000  # return-only episodes per condition for the population bounds
    bootstrap_resamples: int = 1000  # episode-level bootstrap of delta_A
    smoothing_budgets: dict | None = None  # threat -> budgets; None: DEFAULT_SMOOTHING, {}: none
    smoothing_episodes: int = 4000
    threats: tuple[str, ...] = SUITE_DEFAULT  # the attack suite (certify.report_suite); () skips it
    threat_budgets: tuple[float, ...] = SUITE_BUDGETS
    adversary_cache: Path | None = None  # where learned threats are cached (needed when one is named)
    suite_population_episodes: int = 500  # population episodes of a suite condition (white-box: costly)
    # of a searched condition (fixed-search flies 60 candidate biases per episode): its bound is
    # wider for it, and says so through its n
    search_population_episodes: int = 100


def stage_checkpoints(policy: Path) -> list[Path]:
    """Stage checkpoints of a curriculum run: stages/stage_NN.safetensors or stage_NN.safetensors
    beside the policy (its folder)."""
    folder = Path(policy) if Path(policy).is_dir() else Path(policy).parent
    return sorted(folder.glob("stages/stage_*.safetensors")) or sorted(folder.glob("stage_*.safetensors"))


def _noisy_actor(actor, scale: float, gen: torch.Generator):
    clone = type(actor)(actor.obs_dim, actor.act_dim, actor.hidden, actor.normalizer)
    clone.load_state_dict(actor.state_dict())
    with torch.no_grad():
        for p in clone.body.parameters():
            p.add_(scale * p.abs().mean() * torch.randn(p.shape, generator=gen))
    return clone.eval()


def run_report(cfg: ReportConfig) -> dict:
    """Compute the report and write it to cfg.out. The output folder is checked first (OutputError
    before any work: see common.outputs); torch runs single-threaded for the duration (same seed,
    same numbers) and the caller's thread count is restored."""
    from common.torch_threads import single_threaded

    staged = StagedOutput(cfg.out, "report", inputs=[cfg.policy, cfg.attacker])
    with single_threaded():
        return _run_report(cfg, staged)


@dataclass
class _Run:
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
    delta_each: float = 0.0  # each statistical statement's share of the report-wide δ (report_sections)

    def collect(self, actor, condition: Threat, n: int, seed: int, **kw) -> Episodes:
        return collect(actor, self.env_cfg, condition, n, seed=seed, attacker=(self.attacker.actor, self.attacker.critic),
                       attacker_sigma=self.sigma, wrap=wrapper_for(self, condition, seed, self.learned), **kw)  # fmt: skip


def _run_report(cfg: ReportConfig, staged: StagedOutput) -> dict:
    """The stages in order (each a function below); the report dict is assembled by `_assemble`."""
    t_start = time.perf_counter()
    bundle = load_policy(cfg.policy)
    attacker = load_policy(cfg.attacker)
    gamma = float(bundle.meta.get("algo_config", {}).get("gamma", 0.99))
    env_cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": cfg.density,
                                   "spoof_planner": cfg.faithful})  # fmt: skip
    stage_eps = bundle.meta.get("stage_eps")
    reference = Threat("pgd", float(stage_eps)) if stage_eps else Threat("clean")
    conditions = [reference] + [c for c in cfg.attacks if c != reference]
    smoothing = DEFAULT_SMOOTHING if cfg.smoothing_budgets is None else cfg.smoothing_budgets
    bar = progress(total=_task_count(cfg, conditions, reference, smoothing), desc="certify report", unit="task",
                   enabled=cfg.progress)  # fmt: skip
    run = _Run(cfg, bundle, attacker, gamma, env_cfg, reference, attacker.normalizer.std.numpy(), bar)
    support = return_support(env_cfg, gamma)
    suite = attack_suite(run)
    extra = [c for c in strongest_conditions(suite) if c not in conditions] if suite else []
    conditions += extra
    bar.total += 3 * len(extra)  # each: two episode sets and a certificate
    statements = statement_count(len(conditions) - 1, sum(len(v) for v in smoothing.values()))
    run.delta_each = cfg.delta / statements

    episodes, population = _episodes(run, conditions)
    paper = {name: paper_td(ep, bundle, gamma) for name, ep in episodes.items()}  # Algorithm 2's TD samples
    tele = {name: telescoping_td(ep, bundle.critic, bundle.actor, gamma) for name, ep in episodes.items()}
    lips = _lipschitz(run, episodes)
    bar.set_postfix_str("auto_LiRPA")  # local output bounds over the PGD-1 ball around reference states
    local = _local_bounds(bundle, episodes[reference.spec()], run.sigma, eps=1.0, seed=cfg.seed)
    bar.update()
    rad = _rademacher(run, episodes[reference.spec()])
    forgetting = _forgetting(run, paper)
    certs = _certificates(run, conditions, paper, tele, population, lips, rad, support)
    setup = SmoothingSetup(bundle.actor, bundle.normalizer.std.numpy(), env_cfg, gamma, support,
                           (attacker.actor, attacker.critic), run.sigma, episodes=cfg.smoothing_episodes,
                           pilot_episodes=min(500, max(50, cfg.smoothing_episodes // 8)),
                           attack_episodes=min(300, max(30, cfg.smoothing_episodes // 13)),
                           delta=run.delta_each, seed=cfg.seed)  # fmt: skip
    smoothed = smoothing_certificates(setup, smoothing, bar)
    bar.close()
    report = _assemble(run, episodes, tele, lips, local, rad, support, population, smoothed, forgetting, certs)
    report.pgd_total_l2 = {name: pgd_total_l2(Threat.parse(name).budget, run.sigma, bundle.normalizer.std.numpy(),
                                              report.outcomes[name]["steps"], env_cfg.max_steps)
                           for name in report.outcomes if Threat.parse(name).kind == "pgd"}  # fmt: skip
    label_delta_share([t for c in certs for t in c.terms] + [t for row in report.smoothing for t in row["terms"]],
                      cfg.delta, statements)  # fmt: skip
    report.attack_suite = suite
    from agents.action_spread import diagnose_bundle

    report.action_diagnostics = diagnose_bundle(bundle, episodes=20, seed=cfg.seed + 20_000)
    from proofs_checks.ledger import run_ledger

    report.theory_ledger = run_ledger(cfg.ledger_examples)
    report.wall_s = time.perf_counter() - t_start
    _write_outputs(cfg, staged, report, paper, tele)
    return report.to_dict()


def _episodes(run: _Run, conditions: list[Threat]) -> tuple[dict[str, Episodes], dict[str, dict]]:
    """Trajectories of every condition (the TD samples), and return-only population episodes
    (other seeds) of every condition and of the clean one."""
    cfg, bar = run.cfg, run.bar
    episodes: dict[str, Episodes] = {}
    for c in conditions:
        bar.set_postfix_str(c.spec())
        episodes[c.spec()] = run.collect(run.bundle.actor, c, cfg.episodes, cfg.seed)
        bar.update()
    population = {}
    for c in ([Threat("clean")] if run.reference.kind != "clean" else []) + conditions:
        bar.set_postfix_str(f"population {c.spec()}")
        n = (cfg.search_population_episodes if c.kind == "fixed-search" else
             cfg.suite_population_episodes if c.kind in SUITE else cfg.population_episodes)  # fmt: skip
        ep = run.collect(run.bundle.actor, c, n, cfg.seed + POP_SEED_OFFSET, keep_trajectories=False)
        population[c.spec()] = {"returns": ep.discounted_returns(run.gamma), "success": ep.terminated,
                              "conflict_free": ep.conflict_steps == 0}  # fmt: skip
        bar.update()
    return episodes, population


def _lipschitz(run: _Run, episodes: dict[str, Episodes]) -> dict:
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


def _task_count(cfg, conditions: list[Threat], reference: Threat, smoothing: dict) -> int:
    """The bar's total: one update per task the stages below run, in their order."""
    members = len(stage_checkpoints(cfg.policy)) or cfg.noise_policies
    return (2 * len(conditions) + (reference.kind != "clean")  # _episodes: TD episodes, population sets
            + (1 if cfg.threats else 0)  # the attack suite
            + 2 + 1 + members + 1  # Lipschitz (critic, actor), auto_LiRPA, Rad_K's class, forgetting
            + len(conditions) - 1  # a certificate per non-reference condition
            + sum(len(v) for v in smoothing.values()))  # fmt: skip


def _rademacher(run: _Run, K: Episodes) -> dict:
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


def _forgetting(run: _Run, paper: dict[str, np.ndarray]) -> dict[str, float]:
    """f^ε = W1(TD of DDPG on clean data, TD of π under PGD-ε) (eq. 18)."""
    run.bar.set_postfix_str("forgetting")
    ddpg_clean = collect(run.attacker.actor, run.env_cfg, Threat("clean"), run.cfg.episodes, seed=run.cfg.seed)
    td_ddpg = paper_td(ddpg_clean, run.attacker, run.gamma)
    run.bar.update()
    return {name: w1(td_ddpg, paper[name]) for name in paper if Threat.parse(name).kind in ("pgd", "clean")}


def _certificates(run: _Run, conditions, paper, tele, population, lips, rad, support) -> list[Certificate]:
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


def _assemble(run: _Run, episodes, tele, lips, local, rad, support, population, smoothed, forgetting, certs) -> Report:
    """The report document (report.json's content): every number with its provenance."""
    cfg, bundle, gamma = run.cfg, run.bundle, run.gamma
    identity_err = max(
        float(np.max(np.abs(t.returns - (t.v0 + np.array([np.sum(gamma ** np.arange(len(d)) * d) for d in t.deltas])))))
        for t in tele.values()
    )
    all_returns = np.concatenate([t.returns for t in tele.values()])
    r_lo, r_hi = reward_range(run.env_cfg)
    stage_log = bundle.meta.get("stage_log")
    outcome = {
        name: {
            "success": float(ep.terminated.mean()),
            "conflict_steps": float(ep.conflict_steps.mean()),
            "discounted_return": float(tele[name].returns.mean()),
            "discounted_return_sem": spread(tele[name].returns)["sem"],
            "steps": float(np.mean([len(r) for r in ep.rew])),
        }
        for name, ep in episodes.items()
    }
    return Report(
        created=dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        machine=f"{platform.machine()}, {platform.python_version()}, torch {torch.__version__}",
        policy=str(cfg.policy),
        policy_meta={k: bundle.meta.get(k) for k in ("algorithm", "variant", "alpha", "seed", "command", "stage_eps")},
        attacker=str(cfg.attacker),
        spoof_mode=SPOOF_MODES[run.env_cfg.spoof_planner],
        reference_condition=run.reference.spec(),
        density=cfg.density,
        episodes=cfg.episodes,
        gamma=gamma,
        horizon=run.env_cfg.max_steps,
        delta=cfg.delta,
        td_form="signed TD of Algorithm 2 with online networks (checkpoints keep no target networks)",
        telescoping_identity_max_error=identity_err,
        lipschitz={
            n: {k: {"value": b.value, "kind": b.kind, "method": b.method, "detail": b.detail} for k, b in d.items()}
            for n, d in lips.items()
        },  # fmt: skip
        lipschitz_reward={
            "piecewise_slope": reward_piecewise_slope(run.env_cfg),
            "global": "inf",
            "note": "the reward is discontinuous (goal bonus, threat band, obstacle surface)",
        },  # fmt: skip
        lipschitz_transition_L_T={
            "value": None,
            "note": "Lemma 3's L_T compares a multivariate W1 of transition "
            "laws with a 1-D W1 of TD laws; not estimable as defined. The proof of Theorem 2 uses L_T = 1.",
        },  # fmt: skip
        local_bounds_auto_lirpa=local,
        rademacher=rad,
        return_range={"sound": support[1] - support[0], "support": list(support),
                      "empirical": float(all_returns.max() - all_returns.min()), "reward_per_step": [r_lo, r_hi]},
        population=population_summary(population, cfg.seed + POP_SEED_OFFSET),
        smoothing=[smoothing_terms(row) for row in smoothed],
        union_bound=union_statement(cfg.delta, len(certs), len(smoothed)),
        beta_sum=float(sum(e["beta"] for e in stage_log)) if stage_log else None,
        stage_log=stage_log,
        forgetting=forgetting,
        outcomes=outcome,
        certificates=certs,
    )  # fmt: skip


def _local_bounds(bundle: PolicyBundle, ref: Episodes, sigma: np.ndarray, eps: float, seed: int, n: int = 32) -> dict:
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


# -- outputs --------------------------------------------------------------------------------


def _write_outputs(cfg: ReportConfig, staged: StagedOutput, report: Report, paper: dict, tele: dict) -> None:
    """Everything into the staging folder, then swapped in (see common.outputs)."""
    with staged as tmp:
        arrays = {}
        for name in paper:
            key = name.replace(":", "_")
            arrays[f"td_paper__{key}"] = paper[name]
            arrays[f"td_telescoping__{key}"] = np.concatenate(tele[name].deltas)
            arrays[f"td_telescoping_lengths__{key}"] = np.array([len(d) for d in tele[name].deltas])
            arrays[f"v0__{key}"] = tele[name].v0
            arrays[f"returns__{key}"] = tele[name].returns
        np.savez_compressed(tmp / "td_samples.npz", **arrays)
        data = report.to_dict()
        report.figures = data["figures"] = figures(tmp, data, paper)
        (tmp / "report.json").write_text(json.dumps(data, indent=2, default=_json_default, allow_nan=False) + "\n")
        doc = build_doc(data)
        (tmp / "report.md").write_text(doc.to_markdown())
        (tmp / "report.html").write_text(doc.to_html(tmp))


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.floating | np.integer | np.bool_):
        return o.item()
    raise TypeError(type(o).__name__)


