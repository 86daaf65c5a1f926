"""The command line of `certify`: every subcommand and option, with its validator."""

from __future__ import annotations

import argparse

from certify.user_input import UserError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not usage + message
        if message.endswith("expected one argument"):  # argparse reads "-1,2,3" as an option
            message += " (a value that starts with '-' needs the form --option=-1,2,3)"
        raise UserError(message)


def _add_spoof_mode(p: argparse.ArgumentParser) -> None:
    p.add_argument("--spoof-mode", choices=["faithful", "observation-only"], default="faithful",
                   help="faithful: the flow field runs on the spoofed position (default); observation-only: on the true one")  # fmt: skip


def _add_receiver(p: argparse.ArgumentParser, default: float | None) -> None:
    from . import arg_types as T

    own = "the policy's environment's, 0 for every shipped policy" if default is None else f"{default:g}"
    p.add_argument("--receiver-sigma", type=T.float_in(0, 1), default=default,
                   help=f"σ of the GNSS receiver's own noise on the perceived position, flown under every condition of "
                        f"the run alike, outside every attacker's budget (default: {own})")  # fmt: skip


def _add_foreign(p: argparse.ArgumentParser) -> None:
    from . import arg_types as T

    p.add_argument("--env", type=T.env_spec, default=None,
                   help="a Gymnasium env id or module:factory: --policy is then a Stable-Baselines3 model zip")  # fmt: skip
    p.add_argument("--vecnormalize", default=None,
                   help="with --env: the SB3 VecNormalize file of the model's training (default: the one saved beside "
                        "the model by SB3 or rl-zoo3, if any)")  # fmt: skip
    p.add_argument("--no-vecnormalize", action="store_true",
                   help="with --env: fly without the VecNormalize file found beside the model")  # fmt: skip
    p.add_argument("--activation", default=None,
                   help="with --env: the hidden activation when the zip does not name it plainly (default: SB3's per algorithm)")  # fmt: skip


def _add_backend(p: argparse.ArgumentParser) -> None:
    from . import arg_types as T

    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local: a process pool over --jobs workers (default); ray: Ray (pip install '.[ray]')")  # fmt: skip
    p.add_argument("--address", type=T.nonempty("an address"), default=None,
                   help="ray backend: the cluster's address, e.g. 10.0.0.1:6379 (default: a local Ray)")  # fmt: skip


def _threat_list() -> str:
    """Every threat kind with its one-line doc and what it takes (certify.attacks.kinds)."""
    from certify.attacks.threats import kind_named, kinds

    lines = ["threats (kind[:budget][:name=value ...]):"]
    for name in kinds(attack=True):
        k = kind_named(name)
        takes = (f" (takes {', '.join(f'{p}=' for p in k.params)})" if k.params else "") if k.takes_budget else \
            " (no budget)"  # fmt: skip
        lines.append(f"  {name:<16} {k.attacker_model}: {k.doc}{takes}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """Every subcommand and option, with its validator (certify.cli.arg_types). One flat list on purpose
    (longer than 80 lines): the whole command line is read in one place."""
    from certify.attacks.threats import kinds

    suite_default = kinds(suite_default=True)

    from . import arg_types as T
    from . import dispatch as D

    p = _Parser(prog="certify", description="The `certify` command: the one entry point of the toolkit.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("rollout", help="fly the fixed-parameter IFDS planner, clean and spoofed, and print metrics")
    r.add_argument("--episodes", type=T.episodes, default=16, help="episodes per (attack, density)")
    r.add_argument("--densities", type=T.densities, default=[1, 4], help="numbers of obstacles, comma-separated, in 1..8")
    r.add_argument("--attacks", type=T.name_list(), default=["none", "fixed", "dynamic"],
                   help="comma-separated: none, fixed (at --bias), dynamic, or a GNSS threat spec "
                        "(fixed:2, varying-search:1, ...)")  # fmt: skip
    r.add_argument("--bias", type=T.bias, default=1.0, help="fixed-spoofing bias magnitude (units)")
    r.add_argument("--seed", type=T.seed, default=0)
    r.add_argument("--spoof-planner", action="store_true", help="the flow field also uses the spoofed position")
    r.add_argument("--json", dest="json_out", default=None, help="also write the metrics as JSON to this file")
    r.set_defaults(func=D.cmd_rollout)

    t = sub.add_parser("train", help="train a policy (DDPG or action-robust RL)")
    t.add_argument("algorithm", choices=["ddpg", "ar", "curad", "sa", "meta", "verifiable"])
    t.add_argument("--alpha", type=T.float_in(0, 1), default=None, help="action-robust mixing alpha in [0, 1] (ar; default 0.1)")
    t.add_argument("--variant", choices=["nr", "pr", "mne"], default=None, help="ar variant (default nr)")
    t.add_argument("--preset", choices=["smoke", "quick", "paper"], default="quick")
    t.add_argument("--out", type=T.out_path, required=True, help="run directory (checkpoints, logs, policy)")
    t.add_argument("--seed", type=T.seed, default=0)
    t.add_argument("--seeds", type=T.int_list(0, T.MAX_SEED, 64), default=None,
                   help="train one run per seed into --out/seed_<s> (resumable), in parallel over --jobs")  # fmt: skip
    t.add_argument("--jobs", type=T.jobs, default=1, help="with --seeds: worker processes, or Ray CPUs")
    _add_backend(t)
    t.add_argument("--smoothing-sigma", type=T.float_in(0, 100), default=0.0,
                   help="train with the GNSS smoothing noise in the loop: the faithful mode with a fresh N(0, σ²) offset "
                        "per coordinate on the perceived position at reset and every step (gnss-seq's noise); 0: none")
    t.add_argument("--kappa", type=T.float_in(0, 1e6), default=None,
                   help="verifiable: weight κ of the width of the actor's CROWN-IBP bound over the perceived-position box (default 1)")
    t.add_argument("--tube-radius", type=T.float_in(0, 10), default=None,
                   help="verifiable: ℓ∞ radius r of that box, in position units (default 0.3)")
    t.add_argument("--planner-margin", type=T.float_in(0, 10), default=None,
                   help="train (and save) the policy in an env whose flow field avoids each obstacle as if this much larger "
                        "(EnvConfig.planner_margin; certify verify then verifies that closed loop; default 0)")
    t.add_argument("--resume", action="store_true", help="continue the run saved in --out")
    t.add_argument("--force", action="store_true", help="start over in --out, deleting the run certify wrote there")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument("--from", dest="source", default=None,
                   help="curad: the action-robust policy to adapt (default: the shipped α = 0.1 mixed-Nash expert)")
    t.add_argument("--data-flow", choices=["online", "offline"], default=None,
                   help="curad: online = Algorithm 3 as written (default); offline = collect, then update, per stage")
    t.add_argument("--player-critic", choices=["adapted", "source"], default=None,
                   help="curad: the critic the agent and adversary step on: adapted (Algorithm 3, default) or source "
                        "(the stabilised variant: the expert's critic, frozen)")
    t.add_argument("--td-form", choices=["signed", "squared"], default=None,
                   help="curad: TD errors in the W1 loss: signed (default, the shipped CurAd) or squared (Algorithm 2's "
                        "δ²/σ², with the loss's 1/N)")
    t.add_argument("--expert-td", choices=["snapshot", "trained-eps1"], default=None,
                   help="curad: the expert's TD errors: snapshot (default: the stage-start networks on clean data) or "
                        "trained-eps1 (Algorithm 3, ll. 1404-1406: the trained critic's at PGD ε = 1.0)")
    t.add_argument("--player-action", choices=["policy", "sampled"], default=None,
                   help="curad: where the players' ∇_a Q is taken: policy (default) or sampled (eq. B.8: the minibatch's action)")
    t.add_argument("--stage-rule", choices=["through", "below"], default=None,
                   help="curad: through (default: ε0, ..., ε_max, 9 stages) or below (`while ε < ε_max`: 8 stages)")
    t.add_argument("--as-written", action="store_true",
                   help="curad: Algorithm 3's text for all four above (each may still be given): squared, "
                        "trained-eps1, sampled, below")
    t.add_argument("--explore-episodes", type=T.int_in(0, 10**6), default=None,
                   help="curad online: N_explore, the run's first episodes with uniform random actions (default 16)")
    t.add_argument("--attacker", default=None, help="curad: the PGD attack model (default: the shipped DDPG)")
    t.add_argument("--eps0", type=T.float_in(0, 100), default=None, help="curad: first stage's PGD ε (default 2.0)")
    t.add_argument("--deps", type=T.float_in(0, 100, open_lo=True), default=None, help="curad: ε increment (default 0.25)")
    t.add_argument("--eps-max", type=T.float_in(0, 100), default=None, help="curad: last stage's ε (default 4.0); with --resume, a larger value "
                   "continues a finished run's curriculum")
    t.add_argument("--stop-threshold", type=T.float_in(0, 1e6), default=None, help="curad: stop when β_k falls below this")
    t.add_argument("--bellman-weight", type=T.float_in(0, 1e6), default=None,
                   help="curad: weight of an MSE-to-target term (paper: 0)")  # fmt: skip
    t.set_defaults(func=D.cmd_train)

    e = sub.add_parser("evaluate", help="evaluate a policy per traffic density under an attack")
    e.add_argument("--policy", required=True, help="policy checkpoint (.safetensors, its .json, or their folder)")
    e.add_argument("--attack", default="none",
                   help="none, fixed (at --bias), or any threat spec of certify attack (fixed:2, dynamic, critic:1, ...)")
    e.add_argument("--bias", type=T.bias, default=1.0, help="fixed-spoofing bias magnitude")
    e.add_argument("--densities", type=T.densities, default=[1, 2, 4, 8])
    e.add_argument("--episodes", type=T.episodes, default=100)
    e.add_argument("--seed", type=T.seed, default=0)
    e.add_argument("--jobs", type=T.jobs, default=1, help="worker processes (densities run in parallel)")
    _add_backend(e)
    _add_spoof_mode(e)
    e.add_argument("--out", type=T.out_path, required=True)
    _add_foreign(e)
    e.set_defaults(func=D.cmd_evaluate)

    c = sub.add_parser("report", help="certify a policy: Theorem 2 per attack, the telescoping bound, figures")
    c.add_argument("--policy", default=None, help="policy checkpoint (default: the shipped policy)")
    c.add_argument("--attacker", default=None, help="PGD attack model (default: the shipped nominal DDPG)")
    c.add_argument("--attacks", type=T.name_list(), default=None,
                   help="comma-separated: dynamic, fixed:<bias>, pgd:<eps> (default: a sweep)")  # fmt: skip
    c.add_argument("--episodes", type=T.episodes, default=None, help="episodes per condition (default 100; with --env, 64)")
    c.add_argument("--density", type=T.density, default=4, help="obstacles (default 4: where conflicts happen)")
    c.add_argument("--delta", type=T.probability, default=0.05, help="report-wide confidence: every statistical term holds together with probability >= 1-δ "
                        "(δ is split over the report's statements, each term names its share)")  # fmt: skip
    c.add_argument("--seed", type=T.seed, default=0)
    c.add_argument("--noise-policies", type=T.int_in(1, 64), default=8, help="size of the parameter-noise class for Rad_K")
    c.add_argument("--no-lipsdp", action="store_true", help="skip LipSDP (product-of-norms upper bound only)")
    c.add_argument("--population-episodes", type=T.int_in(2, T.MAX_EPISODES), default=2000,
                   help="return-only episodes per condition for the population bounds (default 2000)")  # fmt: skip
    c.add_argument("--bootstrap-resamples", type=T.int_in(1000, 100_000), default=1000,
                   help="episode-level bootstrap resamples for delta_A's upper bound (at least 1000)")  # fmt: skip
    c.add_argument("--smoothing", type=T.smoothing_budgets, default=None,
                   help="policy-smoothing certificates: 'gnss:0.25,0.5,1;obs:1,4' (the default), gnss-seq:β (every bias "
                        "sequence with norm <= β per step, adaptive ones included) or 'none'")  # fmt: skip
    c.add_argument("--smoothing-episodes", type=T.int_in(100, T.MAX_EPISODES), default=None,
                   help="clean smoothed episodes (default 4000; with --env, 500)")  # fmt: skip
    c.add_argument("--threats", type=T.name_list(), default=None,
                   help="the attack suite run on the policy (certify attack's threats), whose strongest per budget "
                        f"is certified too: default {','.join(suite_default)}; 'none' skips it")  # fmt: skip
    c.add_argument("--threat-budgets", type=T.float_list(0, 100, max_items=8), default=None,
                   help="the suite's budgets (default 1): ε (σ units) for observation threats, bias norm for GNSS")  # fmt: skip
    c.add_argument("--adversary-cache", type=T.out_path, default=None,
                   help="where learned threats are cached (default: certify-adversaries/ beside --out)")  # fmt: skip
    c.add_argument("--quiet", action="store_true")
    _add_spoof_mode(c)
    c.add_argument("--out", type=T.out_path, default="report")
    _add_foreign(c)
    c.add_argument("--reward-range", type=T.reward_range, default=None,
                   help="with --env: a sound per-step reward range LO,HI for the population and smoothing bounds "
                        "(known for Pendulum-v1 and MountainCarContinuous-v0)")  # fmt: skip
    c.set_defaults(func=D.cmd_report)

    pr = sub.add_parser("proofs", help="property-check the paper's lemmas and theorems: the ledger")
    pr.add_argument("--max-examples", type=T.int_in(1, 100_000), default=200, help="hypothesis examples per statement and form")
    pr.add_argument("--json", action="store_true")
    pr.set_defaults(func=D.cmd_proofs)

    f = sub.add_parser("forgetting", help="the forgetting value f^eps (eq. 18) against PGD strength")
    f.add_argument("--policy", required=True)
    f.add_argument("--attacker", default=None, help="the nominal DDPG (reference TD and PGD model)")
    f.add_argument("--eps", type=T.eps_grid(), default="1:5:0.25", help="lo:hi:step or a comma-separated list")
    f.add_argument("--episodes", type=T.episodes, default=50)
    f.add_argument("--repeats", type=T.int_in(1, 1000), default=4, help="independent batches for the spread")
    f.add_argument("--seed", type=T.seed, default=0)
    f.add_argument("--out", type=T.out_path, default=None)
    f.set_defaults(func=D.cmd_forgetting)

    mo = sub.add_parser("monitor", help="measure the runtime TD-gap monitor: detection, delay, false alarms, ROC, fallback")
    mo.add_argument("--policy", required=True)
    mo.add_argument("--attack", default=None, help="dynamic (the default) or fixed:<bias>; with --env, KIND:EPS (default critic:0.1)")
    mo.add_argument("--onset", type=T.int_in(0, 100_000), default=0, help="fixed attack: the step its bias switches on")
    mo.add_argument("--fallback", choices=["ifds", "none"], default="ifds")
    mo.add_argument("--fallback-params", type=T.float_list(0.1, 3.0, max_items=3, distinct=False), default=[1.0, 1.5, 1.5],
                    help="the IFDS fallback's fixed (ρ0, σ0, θ) (default 1,1.5,1.5)")  # fmt: skip
    mo.add_argument("--fallback-margin", type=T.float_in(0, 100), default=0.0,
                    help="while the fallback flies, its field avoids each obstacle as if this much larger (above "
                         "the position error no detector removes, its clearance implies the true one; default 0)")
    mo.add_argument("--fallback-goal-floor", type=T.float_in(0, 100), default=0.0,
                    help="while the fallback flies, its field keeps avoiding obstacles as if the goal were at least "
                         "this far (near the goal IFDS fades them out, so a UAV circling a goal it believes reached "
                         "would not dodge; default 0)")
    mo.add_argument("--episodes", type=T.int_in(1, 10_000), default=100,
                    help="attacked episodes, and the clean episodes of the reference TD law")  # fmt: skip
    mo.add_argument("--clean-test", type=T.int_in(1, 100_000), default=500,
                    help="clean episodes on which the false alarms are counted")  # fmt: skip
    mo.add_argument("--calibration", type=T.int_in(1, 100_000), default=500, help="clean episodes for the thresholds")
    mo.add_argument("--false-alarm", type=T.float_in(0, 1, open_lo=True, open_hi=True), default=0.01,
                    help="false-alarm rate per clean episode the thresholds guarantee")  # fmt: skip
    mo.add_argument("--threshold-rule", choices=["pac", "conformal"], default="pac",
                    help="pac: false alarms <= the rate with probability >= 1 - --threshold-delta over the calibration "
                         "episodes drawn (training-conditional); conformal: <= the rate on average over calibration "
                         "draws (marginal; a given draw exceeds it about half the time)")  # fmt: skip
    mo.add_argument("--threshold-delta", type=T.float_in(0, 1, open_lo=True, open_hi=True), default=0.05,
                    help="the PAC rule's δ (default 0.05)")  # fmt: skip
    mo.add_argument("--density", type=T.density, default=4)
    mo.add_argument("--window", type=T.int_in(1, 100_000), default=50, help="the TD monitor's window (steps)")
    mo.add_argument("--seed", type=T.seed, default=0)
    mo.add_argument("--quiet", action="store_true")
    _add_spoof_mode(mo)
    _add_receiver(mo, 0.05)
    mo.add_argument("--out", type=T.out_path, required=True)
    _add_foreign(mo)
    mo.set_defaults(func=D.cmd_monitor)

    at = sub.add_parser("attack", help="every threat of the suite at each budget against a policy, and the strongest",
                        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_threat_list())  # fmt: skip
    at.add_argument("--policy", required=True)
    at.add_argument("--budget", type=T.float_list(0, 100, max_items=16), default=None,
                    help="budgets, comma-separated: ε (σ units) for observation threats, bias norm for fixed "
                         "(default 1; with --env, 0.1,0.2)")  # fmt: skip
    at.add_argument("--threats", type=T.name_list(), default=None, help="comma-separated (default: every threat)")
    at.add_argument("--attacker", default=None, help="the transfer threat's model (default: the shipped DDPG)")
    at.add_argument("--adversary-cache", type=T.out_path, default=None,
                    help="where learned adversaries are cached (default: certify-adversaries/ beside --out)")  # fmt: skip
    at.add_argument("--episodes", type=T.int_in(1, 10_000), default=None, help="default 100; with --env, 64")
    at.add_argument("--density", type=T.density, default=1)
    at.add_argument("--seed", type=T.seed, default=0)
    at.add_argument("--quiet", action="store_true")
    at.add_argument("--jobs", type=T.jobs, default=1, help="worker processes (threats run in parallel)")
    _add_backend(at)
    _add_spoof_mode(at)
    _add_receiver(at, None)
    at.add_argument("--out", type=T.out_path, required=True)
    _add_foreign(at)
    at.set_defaults(func=D.cmd_attack)

    dg = sub.add_parser("diagnose", help="does each policy use its observation? seeing vs blind vs the best fixed action")
    dg.add_argument("--methods", type=T.name_list(), default=None, help="shipped methods (default: all), or none")
    dg.add_argument("--policies", type=T.policy_pairs, default=None,
                    help="name=path pairs; a training-seed folder (seed_<k>/) is one row per seed")
    dg.add_argument("--densities", type=T.int_list(1, 8), default=None,
                    help="traffic densities to check at (default: each policy's own); the best fixed action is searched per density")
    dg.add_argument("--recorded", type=T.policy_pairs, default=None,
                    help="name=FILE pairs: training seeds whose files are not kept, from their recorded diagnostics "
                         "(a `certify train --seeds` summary, e.g. docs/seeds/ddpg.seeds.json); the name's policy gives the env config")
    dg.add_argument("--episodes", type=T.int_in(2, 10_000), default=20)
    dg.add_argument("--seed", type=T.seed, default=20_000, help="first episode seed")
    dg.add_argument("--write-fixed", type=T.out_path, default=None,
                    help="also write the best fixed action of each --fixed-seeds search as a constant policy, DIR/seed_<k>")
    dg.add_argument("--fixed-seeds", type=T.int_list(0, 1_000), default=[0, 1, 2, 3, 4])
    dg.add_argument("--results", type=T.out_path, default=None, help="also write the markdown table here")
    dg.add_argument("--json", type=T.out_path, default=None, help="also write every row as JSON here")
    dg.set_defaults(func=D.cmd_diagnose)

    cm = sub.add_parser("compare", help="the paper's comparison of all methods under fixed and dynamic spoofing")
    cm.add_argument("--episodes", type=T.episodes, default=100)
    cm.add_argument("--densities", type=T.densities, default=[1, 2, 3, 4, 5, 6, 7, 8])
    cm.add_argument("--biases", type=T.float_list(0, 100), default=[0.25, 0.5, 1.0, 2.0], help="fixed-spoofing bias magnitudes")
    cm.add_argument("--policies", type=T.policy_pairs, default=None, help="name=path pairs overriding or adding methods")
    cm.add_argument("--methods", type=T.name_list(), default=None,
                    help="subset of DDPG,PR-MDP,NR-MDP,MNE,SA-MDP,Meta-adv,CurAd,CurAd-stab,CurAd-offline,CurAd-as-written,Fixed-action, or none (default: all, which --policies "
                         "may override by name)")  # fmt: skip
    cm.add_argument("--seed", type=T.seed, default=0)
    cm.add_argument("--jobs", type=T.jobs, default=2, help="worker processes (jobs run in parallel)")
    _add_backend(cm)
    cm.add_argument("--threats", type=T.name_list(), default=None,
                    help=f"the attack suite per method (certify attack's threats; default {','.join(suite_default)}; "
                         "learned ones are trained per method and cached); 'none' skips it")  # fmt: skip
    cm.add_argument("--budgets", type=T.float_list(0, 100, max_items=8), default=[1.0], help="the suite's budgets")
    cm.add_argument("--attack-density", type=T.density, default=4, help="obstacles for the suite (default 4)")
    cm.add_argument("--attacker", default=None, help="the transfer threat's model (default: the shipped DDPG)")
    cm.add_argument("--adversary-cache", type=T.out_path, default=None,
                    help="where learned threats are cached (default: certify-adversaries/ beside --out)")  # fmt: skip
    cm.add_argument("--results", type=T.out_path, default=None, help="also write the results page here (e.g. docs/RESULTS.md)")
    cm.add_argument("--out", type=T.out_path, required=True)
    cm.set_defaults(func=D.cmd_compare)

    ve = sub.add_parser("verify", help="formal closed-loop safety under GNSS spoofing: reachable sets, certified "
                                       "clearance, counterexample search")  # fmt: skip
    ve.add_argument("--policy", default=None, help="policy checkpoint (default: the shipped DDPG), or ifds[:ρ0,σ0,θ]: "
                    "the IFDS planner with fixed parameters (the monitor's fallback), in the shipped DDPG's env")
    ve.add_argument("--planner-margin", type=T.float_in(0, 100), default=None,
                    help="the flow field avoids each obstacle as if this much larger (EnvConfig.planner_margin; "
                         "the monitor's --fallback-margin; default: the policy env's, 0)")  # fmt: skip
    ve.add_argument("--planner-goal-floor", type=T.float_in(0, 100), default=None,
                    help="the flow field keeps avoiding obstacles as if the goal were at least this far "
                         "(EnvConfig.planner_goal_floor; the monitor's --fallback-goal-floor; default: the policy env's, 0)")
    ve.add_argument("--patterns", type=T.int_list(0, 7, 8), default=list(range(8)), help="obstacle patterns (0..7)")
    ve.add_argument("--density", type=T.int_in(1, 4), default=1,
                    help="obstacles per scene: pattern p flies among the patterns p, p+1, ..., p+N-1 (mod 8), each "
                         "on its known trajectory, the nearest one observed (default 1)")  # fmt: skip
    ve.add_argument("--threat", default=None,
                    help="a GNSS threat spec of certify attack (fixed:0.5, dynamic, varying-search:1:rate=1.2, ...): "
                         "its kind gives the offset set (instead of --bias, --bias-rate, --wander, --receiver-noise, --late-onset)")
    ve.add_argument("--bias", type=T.float_in(0, 10), default=0.05, help="β: ||b_t||∞ <= β at every step")
    ve.add_argument("--bias-rate", type=T.float_in(0, 20), default=None,
                    help="ρ: also ||b_t - b_(t-1)||∞ <= ρ (0: one constant bias, the fixed attack; the dynamic "
                         "attack's rate cap is r_max·dt = 0.12); default: every sequence")  # fmt: skip
    ve.add_argument("--wander", type=T.float_in(0, 10), default=0.0,
                    help="w: b_t = m_t + e_t, m_t in the set of --bias/--bias-rate, ||e_t||∞ <= w free at every "
                         "step (with --bias-rate 0: a constant bias plus a drift within w of it, the part of a "
                         "slow drift the monitor's GNSS checks miss; default 0)")  # fmt: skip
    ve.add_argument("--receiver-noise", type=T.float_in(0, 1), default=0.0,
                    help="σ of the receiver's Gaussian noise on the perceived position, inside the threat: the "
                         "certificate then holds with probability >= 1 - --noise-p over the noise (default 0: "
                         "none, β bounds the whole offset)")  # fmt: skip
    ve.add_argument("--noise-p", type=T.float_in(1e-12, 0.5), default=1e-3,
                    help="the probability the noise may leave its box kσ (k by a union bound; default 1e-3)")
    ve.add_argument("--late-onset", action="store_true",
                    help="the bias is 0 until an unknown step, then any sequence of the set (the monitor's attack)")
    ve.add_argument("--start-box", type=T.float_in(0, 5), default=0.05, help="start positions: start ± this")
    ve.add_argument("--start", type=T.float_list(-1e4, 1e4, max_items=3, distinct=False), default=[0.5, 2.5, 5.5],
                    help="the start box's centre (default 0.5,2.5,5.5: the middle of the env's start region)")  # fmt: skip
    ve.add_argument("--horizon", type=T.int_in(1, 100_000), default=None,
                    help="a fixed number of steps (default: through the whole encounter, to the episode's end: "
                         "each reachable box stops where its exposure has soundly ended)")  # fmt: skip
    ve.add_argument("--splits", type=T.int_in(0, 4096), default=16, help="budget of bisections")
    ve.add_argument("--split", choices=["start", "set"], default="start",
                    help="start: bisect the start box and rerun from step 0; set: bisect the reachable set where "
                         "it fails, a few steps back (the start box and the earlier biases; with --bias-rate, back to "
                         "step 0: certify.reach.tree)")  # fmt: skip
    ve.add_argument("--pieces", type=T.int_in(0, 16), default=4,
                    help="also bound each step on pieces³ pieces of the perceived box and join them (certify.reach."
                         "pieces); each bound keeps the tighter; 0 or 1: off")  # fmt: skip
    ve.add_argument("--domain", default="affine", metavar="NAME",
                    help="the reachable sets' representation (certify.reach.domain): affine (default: dependencies "
                         "kept, order-reduced), interval (plain boxes), or one a module in certify/reach/domains/ "
                         "registers")  # fmt: skip
    ve.add_argument("--precision", choices=["float32", "float64"], default="float32",
                    help="how the closed loop evaluates the actor (float32: the env's policy)")  # fmt: skip
    ve.add_argument("--samples", type=T.int_in(1, 1_000_000), default=10_000, help="sampled attacked trajectories")
    ve.add_argument("--search-restarts", type=T.int_in(1, 1024), default=16)
    ve.add_argument("--search-iterations", type=T.int_in(0, 10_000), default=40)
    ve.add_argument("--seed", type=T.seed, default=0)
    ve.add_argument("--jobs", type=T.jobs, default=1, help="worker processes (patterns run in parallel)")
    _add_backend(ve)
    ve.add_argument("--quiet", action="store_true")
    ve.add_argument("--out", type=T.out_path, required=True)
    ve.set_defaults(func=D.cmd_verify)

    sw = sub.add_parser("sweep", help="an evaluation grid into a resumable store (local pool or Ray)")
    sw.add_argument("--methods", type=T.name_list(), default=None, help="shipped methods: DDPG,PR-MDP,NR-MDP,MNE,SA-MDP,Meta-adv,CurAd,CurAd-stab,CurAd-offline,CurAd-as-written,Fixed-action")
    sw.add_argument("--policies", type=T.policy_pairs, default=None, help="name=path pairs")
    sw.add_argument("--threats", type=T.name_list(), default=["none", "fixed:1", "dynamic"],
                    help="none, dynamic, fixed:<bias>, or another threat spec (default none,fixed:1,dynamic)")  # fmt: skip
    sw.add_argument("--densities", type=T.densities, default=[1, 4])
    sw.add_argument("--seeds", type=T.int_list(0, T.MAX_SEED), default=[0])
    sw.add_argument("--episodes", type=T.episodes, default=100, help="per (method, threat, density, seed)")
    sw.add_argument("--block", type=T.episodes, default=100, help="episodes per job (divides --episodes)")
    sw.add_argument("--jobs", type=T.jobs, default=2, help="local worker processes, or Ray CPUs for a local Ray")
    sw.add_argument("--merge", type=T.nonempty("--merge"), default=None,
                    help="an earlier sweep's summary.json whose other methods, on the same tasks, join this one's aggregate and page")
    _add_backend(sw)
    _add_spoof_mode(sw)
    sw.add_argument("--store", type=T.out_path, required=True, help="the sweep's folder: rerun the same command to resume")
    sw.add_argument("--results", type=T.out_path, default=None,
                    help="also write the multi-seed results page here (methods given as `certify train --seeds` folders)")
    sw.set_defaults(func=D.cmd_sweep)
    return p
