"""`certify report`: estimate every quantity of Theorem 2 for a policy, certify each attack, and
write report.md, report.html, report.json, td_samples.npz and PNG figures.

The output directory is built beside --out under a temporary name and renamed into place at the
end, so a failed run leaves no half-written report.
"""

from __future__ import annotations

import base64
import datetime as dt
import json
import math
import platform
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from agents.checkpoint import PolicyBundle, load_policy
from envs import EnvConfig

from . import lipschitz as lip
from .certificate import certificate_for_attack
from .collect import Condition, Episodes, collect
from .rademacher import empirical_rademacher, massart_bound
from .telescoping import paper_td, population_slack, telescoping_bound, telescoping_td
from .wasserstein import w1, w1_bootstrap

DEFAULT_ATTACKS = "fixed:0.25,fixed:0.5,fixed:1,fixed:2,dynamic,pgd:1,pgd:2,pgd:3,pgd:4,pgd:5"


@dataclass
class ReportConfig:
    policy: Path
    attacker: Path
    attacks: list[Condition]
    episodes: int
    out: Path
    seed: int = 0
    delta: float = 0.05
    density: int = 1
    noise_policies: int = 8
    noise_scale: float = 0.01
    lipsdp: bool = True
    progress: bool = True
    ledger_examples: int = 100


def reward_range(cfg: EnvConfig) -> tuple[float, float]:
    """Per-step reward bounds over every state reachable within the step budget (analytic)."""
    l1, l2, l3 = cfg.reward_weights
    d0 = cfg.start_goal_distance
    far = d0 + math.sqrt(3) * cfg.start_jitter + cfg.max_speed * cfg.dt * cfg.max_steps
    r_in_min, r_in_max = -2.0 * l1, -1.0 * l1  # (d - R)/R - 1 for d in [0, R]
    r_out_min = l2 * (-far / d0) + l3 * (
        -(cfg.threat_band / (min(cfg.obstacle_axes) + cfg.threat_band)) - cfg.threat_offset
    )
    r_out_max = l2 * cfg.goal_bonus
    return min(r_in_min, r_out_min), max(r_in_max, r_out_max)


def reward_piecewise_slope(cfg: EnvConfig) -> float:
    """Largest gradient norm of the reward on its continuous pieces, in the observation (spheres)."""
    l1, l2, l3 = cfg.reward_weights
    r_in = abs(l1) / min(cfg.obstacle_axes)
    band = math.hypot(abs(l3) / (min(cfg.obstacle_axes) + cfg.threat_band), abs(l2) / cfg.start_goal_distance)
    free = abs(l2) / cfg.start_goal_distance
    return max(r_in, band, free)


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


def _fig_path(tmp: Path, name: str) -> Path:
    (tmp / "figures").mkdir(exist_ok=True)
    return tmp / "figures" / name


def run_report(cfg: ReportConfig) -> dict:
    t_start = time.perf_counter()
    torch.set_num_threads(1)
    bundle = load_policy(cfg.policy)
    attacker = load_policy(cfg.attacker)
    gamma = float(bundle.meta.get("algo_config", {}).get("gamma", 0.99))
    env_cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": cfg.density})
    H = env_cfg.max_steps
    stage_eps = bundle.meta.get("stage_eps")
    reference = Condition("pgd", float(stage_eps)) if stage_eps else Condition("clean")
    sigma = attacker.normalizer.std.numpy()
    stage_log = bundle.meta.get("stage_log")
    beta_sum = float(sum(s["beta"] for s in stage_log)) if stage_log else None

    conditions = [reference] + [c for c in cfg.attacks if c != reference]
    episodes: dict[str, Episodes] = {}
    bar = tqdm(
        total=len(conditions) + cfg.noise_policies + 4,
        desc="certify report",
        unit="task",
        disable=not cfg.progress or None,
    )
    for c in conditions:
        bar.set_postfix_str(c.name)
        episodes[c.name] = collect(bundle.actor, env_cfg, c, cfg.episodes, seed=cfg.seed,
                                   attacker=(attacker.actor, attacker.critic), attacker_sigma=sigma)  # fmt: skip
        bar.update()
    K = episodes[reference.name]

    # TD samples: the paper's (Algorithm 2) and the telescoping ones
    paper = {name: paper_td(ep, bundle, gamma) for name, ep in episodes.items()}
    tele = {name: telescoping_td(ep, bundle.critic, bundle.actor, gamma) for name, ep in episodes.items()}
    identity_err = max(
        float(np.max(np.abs(t.returns - (t.v0 + np.array([np.sum(gamma ** np.arange(len(d)) * d) for d in t.deltas])))))
        for t in tele.values()
    )

    # Lipschitz brackets on the box covering every observation seen
    all_obs = np.concatenate([np.concatenate(ep.obs) for ep in episodes.values()])
    low, high = all_obs.min(axis=0), all_obs.max(axis=0)
    sample = all_obs[np.random.default_rng(cfg.seed).integers(0, len(all_obs), 2000)]
    lips = {}
    for name, layers in (("critic", lip.critic_state_layers(bundle.critic)), ("actor", lip.actor_layers(bundle.actor))):
        bar.set_postfix_str(f"Lipschitz {name}")
        entry = {
            "lower": lip.empirical_lower_bound(layers, sample, low, high, seed=cfg.seed),
            "product": lip.product_of_norms(layers),
        }
        if cfg.lipsdp:
            entry["lipsdp"] = lip.lipsdp_neuron(layers)
        lips[name] = entry
        bar.update()
    lq_lower = lips["critic"]["lower"].value
    lq_upper = min(b.value for k, b in lips["critic"].items() if k != "lower")
    lr_piece = reward_piecewise_slope(env_cfg)

    # local output bounds (auto_LiRPA CROWN) over the PGD-1 ball around reference states
    bar.set_postfix_str("auto_LiRPA")
    local = _local_bounds(bundle, K, sigma, eps=1.0, seed=cfg.seed)
    bar.update()

    # Rademacher term over a finite policy class, all on the reference episodes (same seeds): the
    # curriculum's stage policies when their checkpoints lie beside the policy, else the policy
    # and a parameter-noise neighbourhood of it
    gen = torch.Generator().manual_seed(cfg.seed)
    returns_class = [K.discounted_returns(gamma)]
    stage_files = stage_checkpoints(cfg.policy)
    members = [load_policy(f).actor for f in stage_files] if stage_files else [
        _noisy_actor(bundle.actor, cfg.noise_scale, gen) for _ in range(cfg.noise_policies)]  # fmt: skip
    for actor in members:
        ep = collect(actor, env_cfg, reference, cfg.episodes, seed=cfg.seed, attacker=(attacker.actor, attacker.critic),
                     attacker_sigma=sigma)  # fmt: skip
        returns_class.append(ep.discounted_returns(gamma))
        bar.update()
    F = np.stack(returns_class)
    rad = empirical_rademacher(F, seed=cfg.seed, delta=cfg.delta)
    rad["massart"] = massart_bound(F)
    rad["class"] = (f"the policy and its {len(stage_files)} curriculum stage policies" if stage_files else
                    f"the policy and {cfg.noise_policies} parameter-noise neighbours (scale {cfg.noise_scale})")  # fmt: skip
    r_lo, r_hi = reward_range(env_cfg)
    z = (1 - gamma**H) / (1 - gamma)
    c_sound = (r_hi - r_lo) * z
    all_returns = np.concatenate([t.returns for t in tele.values()])
    c_emp = float(all_returns.max() - all_returns.min())

    # forgetting f^ε = W1(TD of DDPG on clean data, TD of π under PGD-ε)
    bar.set_postfix_str("forgetting")
    ddpg_clean = collect(attacker.actor, env_cfg, Condition("clean"), cfg.episodes, seed=cfg.seed)
    td_ddpg = paper_td(ddpg_clean, attacker, gamma)
    forgetting = {name: w1(td_ddpg, paper[name]) for name in paper if name.startswith("pgd") or name == "clean"}
    bar.update()

    certs = []
    for c in conditions[1:]:
        a = tele[c.name]
        tb = telescoping_bound(a, tele[reference.name], gamma, H)
        ci = w1_bootstrap(paper[c.name], paper[reference.name], resamples=100, seed=cfg.seed)
        certs.append(certificate_for_attack(
            attack=c.name, reference=reference.name, returns_a=a.returns, returns_k=tele[reference.name].returns,
            delta_a=ci.estimate, delta_a_ci=(ci.low, ci.high), lip_q_lower=lq_lower, lip_q_upper=lq_upper,
            lip_r_piecewise=lr_piece, rad=rad, c_sound=c_sound, c_empirical=c_emp, gamma=gamma, horizon=H,
            delta=cfg.delta, telescoping=tb, telescoping_slack=population_slack(c_sound, a.returns.size, K.n, cfg.delta),
            beta_sum=beta_sum,
        ))  # fmt: skip
    bar.close()

    outcome = {
        name: {
            "success": float(ep.terminated.mean()),
            "conflict_steps": float(ep.conflict_steps.mean()),
            "discounted_return": float(tele[name].returns.mean()),
            "discounted_return_sem": float(tele[name].returns.std(ddof=1) / math.sqrt(ep.n)) if ep.n > 1 else 0.0,
            "steps": float(np.mean([len(r) for r in ep.rew])),
        }
        for name, ep in episodes.items()
    }
    report = {
        "format": "certify-rl/report",
        "version": 1,
        "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": f"{platform.machine()}, {platform.python_version()}, torch {torch.__version__}",
        "policy": str(cfg.policy),
        "policy_meta": {
            k: bundle.meta.get(k) for k in ("algorithm", "variant", "alpha", "seed", "command", "stage_eps")
        },
        "attacker": str(cfg.attacker),
        "spoof_mode": "spoof_planner"
        if env_cfg.spoof_planner
        else "observation-only (the flow field uses the true position)",
        "reference_condition": reference.name,
        "density": cfg.density,
        "episodes": cfg.episodes,
        "gamma": gamma,
        "horizon": H,
        "delta": cfg.delta,
        "td_form": "signed TD of Algorithm 2 with online networks (checkpoints keep no target networks)",
        "telescoping_identity_max_error": identity_err,
        "lipschitz": {
            n: {k: {"value": b.value, "kind": b.kind, "method": b.method, "detail": b.detail} for k, b in d.items()}
            for n, d in lips.items()
        },  # fmt: skip
        "lipschitz_reward": {
            "piecewise_slope": lr_piece,
            "global": "inf",
            "note": "the reward is discontinuous (goal bonus, threat band, obstacle surface)",
        },  # fmt: skip
        "lipschitz_transition_L_T": {
            "value": None,
            "note": "Lemma 3's L_T compares a multivariate W1 of transition "
            "laws with a 1-D W1 of TD laws; not estimable as defined. The proof of Theorem 2 uses L_T = 1.",
        },  # fmt: skip
        "local_bounds_auto_lirpa": local,
        "rademacher": rad,
        "return_range": {"sound": c_sound, "empirical": c_emp, "reward_per_step": [r_lo, r_hi]},
        "beta_sum": beta_sum,
        "stage_log": stage_log,
        "forgetting": forgetting,
        "outcomes": outcome,
        "certificates": certs,
    }
    from proofs_checks.ledger import run_ledger

    report["theory_ledger"] = run_ledger(cfg.ledger_examples)
    report["wall_s"] = time.perf_counter() - t_start
    _write_outputs(cfg, report, paper, tele, episodes)
    return report


def _local_bounds(bundle: PolicyBundle, ref: Episodes, sigma: np.ndarray, eps: float, seed: int, n: int = 32) -> dict:
    from .lirpa_compat import output_bounds

    obs = np.concatenate([o[:-1] for o in ref.obs])
    x = torch.as_tensor(obs[np.random.default_rng(seed).integers(0, len(obs), n)], dtype=torch.float32)
    radius = torch.as_tensor(eps * sigma, dtype=torch.float32)
    out = {"eps": eps, "states": n, "method": "CROWN", "kind": "sound upper bound (on the output deviation)"}
    for name, layers in (
        ("actor_pre_tanh", lip.actor_layers(bundle.actor)),
        ("critic_at_zero_action", lip.critic_state_layers(bundle.critic)),
    ):
        net = _layers_module(layers)
        lb, ub = output_bounds(net, x, radius, method="CROWN")
        with torch.no_grad():
            y = net(x)
            dev = torch.maximum(ub - y, y - lb).max(dim=1).values
            samples = (
                x[:, None, :]
                + (2 * torch.rand(x.shape[0], 256, x.shape[1], generator=torch.Generator().manual_seed(seed)) - 1)
                * radius
            )
            emp = (net(samples) - y[:, None, :]).abs().amax(dim=(1, 2))
        out[name] = {"bound_mean": float(dev.mean()), "bound_max": float(dev.max()), "sampled_mean": float(emp.mean()),
                     "sampled_max": float(emp.max()), "contained": bool((emp <= dev + 1e-4).all())}  # fmt: skip
    return out


def _layers_module(layers) -> torch.nn.Sequential:
    mods = []
    for i, (w, b) in enumerate(layers):
        lin = torch.nn.Linear(w.shape[1], w.shape[0])
        with torch.no_grad():
            lin.weight.copy_(torch.as_tensor(w, dtype=torch.float32))
            lin.bias.copy_(torch.as_tensor(b, dtype=torch.float32))
        mods.append(lin)
        if i < len(layers) - 1:
            mods.append(torch.nn.ReLU())
    return torch.nn.Sequential(*mods).eval()


# -- outputs --------------------------------------------------------------------------------


def _write_outputs(cfg: ReportConfig, report: dict, paper: dict, tele: dict, episodes: dict) -> None:
    out = Path(cfg.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        arrays = {}
        for name in paper:
            key = name.replace(":", "_")
            arrays[f"td_paper__{key}"] = paper[name]
            arrays[f"td_telescoping__{key}"] = np.concatenate(tele[name].deltas)
            arrays[f"td_telescoping_lengths__{key}"] = np.array([len(d) for d in tele[name].deltas])
            arrays[f"v0__{key}"] = tele[name].v0
            arrays[f"returns__{key}"] = tele[name].returns
        np.savez_compressed(tmp / "td_samples.npz", **arrays)
        figs = _figures(tmp, report, paper)
        report["figures"] = figs
        (tmp / "report.json").write_text(json.dumps(report, indent=2, default=_json_default, allow_nan=False) + "\n")
        md = _markdown(report)
        (tmp / "report.md").write_text(md)
        (tmp / "report.html").write_text(_html(md, tmp, figs))
        if out.exists():
            old = out.with_name(f".{out.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.floating | np.integer | np.bool_):
        return o.item()
    raise TypeError(type(o).__name__)


def _figures(tmp: Path, report: dict, paper: dict) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = {}
    ref = report["reference_condition"]
    certs = report["certificates"]

    fig, ax = plt.subplots(figsize=(8, 4.5))
    lo, hi = np.percentile(np.concatenate(list(paper.values())), [1, 99])
    bins = np.linspace(lo, hi, 80)
    for name, td in paper.items():
        ax.hist(
            np.clip(td, lo, hi),
            bins=bins,
            histtype="step",
            density=True,
            label=name,
            linewidth=1.5 if name == ref else 1,
        )
    ax.set_xlabel("TD error (Algorithm 2, signed)")
    ax.set_ylabel("density")
    ax.set_yscale("log")
    ax.set_title("TD-error distributions per attack (clipped to the 1-99% range)")
    ax.legend(fontsize=7, ncol=2)
    figs["td_distributions"] = _save(fig, _fig_path(tmp, "td_distributions.png"))

    names = [c["attack"] for c in certs]
    fig, ax = plt.subplots(figsize=(8, 4))
    deltas = [next(t["value"] for t in c["terms"] if t["name"].startswith("delta_A")) for c in certs]
    ax.bar(names, deltas, color="tab:blue")
    ax.set_ylabel(f"W1(TD(A), TD({ref}))")
    ax.set_title("TD-space distance δ_A per attack")
    ax.tick_params(axis="x", rotation=45)
    figs["w1_per_attack"] = _save(fig, _fig_path(tmp, "w1_per_attack.png"))

    fig, ax = plt.subplots(figsize=(9, 4.5))
    x = np.arange(len(certs))
    obs = [c["observed_gap"] for c in certs]
    tm = [_num(next(t["value"] for t in c["terms"] if t["name"].startswith("telescoping bound, mean"))) for c in certs]
    tw = [_num(next(t["value"] for t in c["terms"] if t["name"].startswith("telescoping bound |dV0|"))) for c in certs]
    e41 = [
        _num(next(t["value"] for t in c["terms"] if t["name"] == "eq. 41 bound, lower-bound constants")) for c in certs
    ]
    ax.bar(x - 0.3, obs, 0.2, label="observed gap")
    ax.bar(x - 0.1, tm, 0.2, label="telescoping (mean form, sound)")
    ax.bar(x + 0.1, tw, 0.2, label="telescoping (W1 form, sound)")
    ax.bar(x + 0.3, e41, 0.2, label="eq. 41, lower-bound constants (unproved)")
    ax.set_xticks(x, names, rotation=45)
    ax.set_yscale("log")
    ax.set_ylabel("|E G_A - E G_K| (discounted return)")
    ax.set_title("Bounds vs observed gap per attack (eq. 41 with sound constants is infinite)")
    ax.legend(fontsize=7)
    figs["bound_vs_observed"] = _save(fig, _fig_path(tmp, "bound_vs_observed.png"))

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, kind, label in (
        (axes[0], "pgd", "PGD ε (standardized units)"),
        (axes[1], "fixed", "fixed spoofing bias (units)"),
    ):
        pts = sorted((float(c["attack"].split(":")[1]), c) for c in certs if c["attack"].startswith(kind + ":"))
        if not pts:
            ax.set_visible(False)
            continue
        s = [p[0] for p in pts]
        o = report["outcomes"]
        mean = [o[p[1]["attack"]]["discounted_return"] for p in pts]
        sem = [o[p[1]["attack"]]["discounted_return_sem"] for p in pts]
        ax.errorbar(s, mean, yerr=1.96 * np.asarray(sem), marker="o", label="observed return (95% CI)")
        ax.plot(
            s,
            [p[1]["lower_bound_on_return"]["telescoping_mean_form"] for p in pts],
            marker="s",
            label="telescoping, mean form (sound on these samples)",
        )
        ax.plot(
            s,
            [p[1]["lower_bound_on_return"]["telescoping_mean_form_population"] for p in pts],
            marker="D",
            label=f"telescoping + Hoeffding (population, 1-δ={1 - report['delta']:g})",
        )
        ax.plot(
            s,
            [p[1]["lower_bound_on_return"]["eq41_lower_constants"] for p in pts],
            marker="^",
            label="eq. 41 lower-bound constants",
        )
        ax.set_xlabel(label)
        ax.set_ylabel("discounted return")
        ax.set_yscale("symlog", linthresh=100)
        ax.legend(fontsize=7)
    fig.suptitle("Return and its certified lower bound against attack strength")
    figs["bound_vs_strength"] = _save(fig, _fig_path(tmp, "bound_vs_strength.png"))

    fig, ax = plt.subplots(figsize=(7, 4))
    for i, (net, d) in enumerate(report["lipschitz"].items()):
        for k, b in d.items():
            ax.scatter(i, b["value"], marker="v" if b["kind"].startswith("lower") else "^", s=60, label=f"{net}: {k}")
    ax.set_xticks(range(len(report["lipschitz"])), list(report["lipschitz"]))
    ax.set_yscale("log")
    ax.set_ylabel("Lipschitz constant in the state (ℓ2)")
    ax.set_title("Lipschitz brackets: lower bound (▼) and sound upper bounds (▲)")
    ax.legend(fontsize=7)
    figs["lipschitz_brackets"] = _save(fig, _fig_path(tmp, "lipschitz_brackets.png"))

    stages = report.get("stage_log") or []
    if stages:
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot([e["eps"] for e in stages], [e["beta"] for e in stages], marker="o", label="β_k")
        ax.plot([e["eps"] for e in stages], [e["w1_loss"] for e in stages], marker="s", label="final W1 loss")
        ax.set_xlabel("curriculum stage ε_k")
        ax.set_yscale("log")
        ax.set_title(f"Stage-wise TD misalignment (Σβ_k = {sum(e['beta'] for e in stages):.3g})")
        ax.legend()
        figs["beta_per_stage"] = _save(fig, _fig_path(tmp, "beta_per_stage.png"))

    f = report["forgetting"]
    pts = sorted((0.0 if k == "clean" else float(k.split(":")[1]), v) for k, v in f.items())
    if pts:
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o")
        ax.set_xlabel("PGD ε")
        ax.set_ylabel("f^ε = W1(TD_DDPG clean, TD_π under PGD-ε)")
        ax.set_title("Catastrophic forgetting (eq. 18)")
        figs["forgetting"] = _save(fig, _fig_path(tmp, "forgetting.png"))
    return figs


def _num(v):
    return float("nan") if isinstance(v, str) else v


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return f"figures/{path.name}"


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if v is None:
        return "—"
    if abs(v) >= 1e4 or (abs(v) < 1e-3 and v != 0):
        return f"{v:.3e}"
    return f"{v:.4g}"


def _markdown(r: dict) -> str:
    lines = [
        "# Certificate report",
        "",
        f"- policy: `{r['policy']}` ({r['policy_meta']['algorithm']}, alpha={r['policy_meta']['alpha']}, "
        f"seed {r['policy_meta']['seed']}); trained by `{r['policy_meta']['command']}`",
        f"- PGD attacker (transfer): `{r['attacker']}`; spoofing mode: {r['spoof_mode']}",
        f"- reference condition K: `{r['reference_condition']}`; density {r['density']}; {r['episodes']} episodes per "
        f"condition; gamma={r['gamma']}, horizon {r['horizon']}, delta={r['delta']}",
        f"- TD: {r['td_form']}; the telescoping identity holds to {r['telescoping_identity_max_error']:.2e} on every episode",
        f"- created {r['created']} on {r['machine']} in {r['wall_s']:.0f} s",
        "",
        "Guarantee kinds: **exact** (computed, no estimate), **statistical** (holds with probability 1-delta, inequality "
        "named), **estimate** (e.g. a lower bound on a constant), **sound upper bound**, **rests on an unproved step**.",
        "",
        "## Outcomes",
        "",
        "| condition | success | steps | conflict steps | discounted return ± sem |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, o in r["outcomes"].items():
        lines.append(f"| {name} | {100 * o['success']:.0f}% | {o['steps']:.1f} | {o['conflict_steps']:.2f} | "
                     f"{o['discounted_return']:.3f} ± {o['discounted_return_sem']:.3f} |")  # fmt: skip
    lines += ["", "## Certificates per attack", "",
              "| attack | observed gap | δ_A | telescoping (mean form) | telescoping (W1) | eq. 41 (lower consts) | eq. 41 (sound consts) |",
              "| --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for c in r["certificates"]:
        t = {x["name"]: x["value"] for x in c["terms"]}
        b = c["bounds"]

        def cell(term, key, t=t, b=b):
            return f"{_fmt(t[term])} ({b[key]['verdict']}, x{_fmt(b[key]['tightness'])})"

        lines.append(
            f"| {c['attack']} | {_fmt(c['observed_gap'])} | {_fmt(t['delta_A = W1(TD(A), TD(K))'])} | "
            f"{cell('telescoping bound, mean form |dV0| + Z_H |dE rho|', 'telescoping_mean_form')} | "
            f"{cell('telescoping bound |dV0| + Z_H W1(rho_A, rho_K)', 'telescoping')} | "
            f"{cell('eq. 41 bound, lower-bound constants', 'eq41_lower_constants')} | "
            f"{cell('eq. 41 bound, sound constants', 'eq41_sound_constants')} |"
        )
    lines += ["", "(x = tightness, bound / observed gap.)", "", "## Every term, with its guarantee", ""]
    for c in r["certificates"]:
        lines += [
            f"### {c['attack']} vs {c['reference']}",
            "",
            "| term | value | kind | how |",
            "| --- | --- | --- | --- |",
        ]
        for t in c["terms"]:
            lines.append(f"| {t['name']} | {_fmt(t['value'])} | {t['kind']} | {t['note']} |")
        lines.append("")
    lines += [
        "## Lipschitz constants (ℓ2, in the state)",
        "",
        "| network | bound | value | kind | method |",
        "| --- | --- | --- | --- | --- |",
    ]
    for net, d in r["lipschitz"].items():
        for k, b in d.items():
            lines.append(f"| {net} | {k} | {_fmt(b['value'])} | {b['kind']} | {b['method']} |")
    lr = r["lipschitz_reward"]
    lines += ["", f"- L_r: global **inf** ({lr['note']}); largest slope of its continuous pieces {_fmt(lr['piecewise_slope'])} (estimate).",
              f"- L_T: {r['lipschitz_transition_L_T']['note']}"]  # fmt: skip
    lb = r["local_bounds_auto_lirpa"]
    for k in ("actor_pre_tanh", "critic_at_zero_action"):
        v = lb[k]
        lines.append(f"- auto_LiRPA {lb['method']} over the PGD ε={lb['eps']} ball, {lb['states']} states, {k}: deviation bound "
                     f"mean {_fmt(v['bound_mean'])} / max {_fmt(v['bound_max'])} (sound) vs sampled max {_fmt(v['sampled_max'])}; "
                     f"all samples inside: {v['contained']}")  # fmt: skip
    rad = r["rademacher"]
    lines += ["", "## Rademacher and concentration", "",
              f"- empirical Rademacher complexity (k={rad['k']} policies: {rad['class']}, n={rad['n']}): "
              f"{_fmt(rad['estimate'])}, upper bound {_fmt(rad['upper_bound'])} (statistical: Monte Carlo + Hoeffding, delta={rad['delta']}); "
              f"Massart {_fmt(rad['massart'])} (exact given the class)",
              f"- return range c: sound {_fmt(r['return_range']['sound'])} (per-step reward in {[round(x, 3) for x in r['return_range']['reward_per_step']]}), "
              f"empirical {_fmt(r['return_range']['empirical'])} (estimate)",
              f"- sum of stage misalignments beta_k: {_fmt(r['beta_sum']) if r['beta_sum'] is not None else 'no curriculum stage log (eq. 42 not applicable)'}",
              "", "## Forgetting (eq. 18)", "", "| condition | f = W1(TD_DDPG clean, TD_π) |", "| --- | --- |"]  # fmt: skip
    for k, v in r["forgetting"].items():
        lines.append(f"| {k} | {_fmt(v)} |")
    lines += ["", "## Theory ledger (`certify proofs`; see docs/THEORY.md)", "",
              "| statement | form | verdict | counterexample |", "| --- | --- | --- | --- |"]  # fmt: skip
    for row in r.get("theory_ledger", []):
        lines.append(f"| {row['statement']} | {row['form']} | {row['verdict']} | {row['counterexample'] or ''} |")
    lines += ["", "## Figures", ""]
    for name, path in r.get("figures", {}).items():
        lines.append(f"![{name}]({path})")
    return "\n".join(lines) + "\n"


def _html(md: str, tmp: Path, figs: dict[str, str]) -> str:
    """A self-contained HTML page: the markdown tables rendered minimally, figures inlined."""
    import html

    body = []
    in_table = False
    for line in md.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if all(set(c) <= {"-", " "} for c in cells):
                continue
            if not in_table:
                body.append("<table>")
                in_table = True
            body.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
            continue
        if in_table:
            body.append("</table>")
            in_table = False
        if line.startswith("!["):
            path = line[line.index("(") + 1 : -1]
            data = base64.b64encode((tmp / path).read_bytes()).decode()
            body.append(f'<p><img src="data:image/png;base64,{data}" style="max-width:100%"></p>')
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{html.escape(line.lstrip('#').strip())}</h{level}>")
        elif line.startswith("- "):
            body.append(f"<li>{html.escape(line[2:])}</li>")
        elif line.strip():
            body.append(f"<p>{html.escape(line)}</p>")
    if in_table:
        body.append("</table>")
    style = "body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}td{border:1px solid #ccc;padding:3px 6px;font-size:13px}"
    return f"<!doctype html><html><head><meta charset='utf-8'><title>Certificate report</title><style>{style}</style></head><body>{''.join(body)}</body></html>\n"


def print_summary(report: dict) -> None:
    print(
        f"certificate report for {report['policy']} (reference {report['reference_condition']}, {report['episodes']} episodes, {report['wall_s']:.0f} s)"
    )
    head = f"{'attack':12} {'success':>7} {'gap':>9} {'delta_A':>9} {'telesc.(mean)':>14} {'telesc.(W1)':>12} {'eq41(low)':>10} {'eq41(sound)':>11}"
    print(head)
    print("-" * len(head))
    for c in report["certificates"]:
        t = {x["name"]: x["value"] for x in c["terms"]}
        o = report["outcomes"][c["attack"]]
        print(
            f"{c['attack']:12} {100 * o['success']:6.0f}% {_fmt(c['observed_gap']):>9} {_fmt(t['delta_A = W1(TD(A), TD(K))']):>9} "
            f"{_fmt(t['telescoping bound, mean form |dV0| + Z_H |dE rho|']):>9} {c['bounds']['telescoping_mean_form']['verdict'][:4]:>4} "
            f"{_fmt(t['telescoping bound |dV0| + Z_H W1(rho_A, rho_K)']):>12} {_fmt(t['eq. 41 bound, lower-bound constants']):>10} "
            f"{_fmt(t['eq. 41 bound, sound constants']):>11}"
        )
    print(f"Lipschitz critic: lower {_fmt(report['lipschitz']['critic']['lower']['value'])}, upper "
          f"{_fmt(min(v['value'] for k, v in report['lipschitz']['critic'].items() if k != 'lower'))}; L_r = inf (discontinuous reward)")  # fmt: skip
