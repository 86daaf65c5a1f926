"""`certify train ddpg|ar`: train a policy with a preset, checkpointing as it goes."""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

from certify.spread_text import plus_minus
from certify.user_input import UserError, load_checked, nominal_ddpg, shipped_expert
from common.outputs import OutputError
from common.run_dir import RunDir
from common.torch_threads import single_threaded


@single_threaded()  # same seed, same numbers; the env is the bottleneck anyway
def run_train(args: argparse.Namespace) -> int:
    from agents.checkpoint import CheckpointError
    from agents.trainer import Trainer, config_from_args

    # an option of another algorithm was refused by the CLI (certify.cli.main._moot_options)
    if args.algorithm != "curad":
        try:
            acfg, tcfg = config_from_args(args.algorithm, args.preset, args.seed, args.alpha, args.variant)
        except ValueError as e:
            raise UserError(str(e)) from None
        tcfg.smoothing_sigma = float(args.smoothing_sigma)
        if args.planner_margin is not None:
            tcfg.env = {**tcfg.env, "planner_margin": float(args.planner_margin)}
        for name in ("kappa", "tube_radius"):  # verifiable's (refused for the others)
            if getattr(args, name, None) is not None:
                setattr(acfg, name, float(getattr(args, name)))
    if args.seeds is not None:
        return _run_seeds(args)
    if args.algorithm == "curad":
        return _run_curad(args)
    out = Path(args.out)
    if args.resume and args.force:
        raise UserError("--resume and --force exclude each other")
    try:
        run = RunDir(out, args.algorithm, resume=args.resume, force=args.force)
    except OutputError as e:
        raise UserError(str(e)) from None
    command = "certify " + " ".join(shlex.quote(a) for a in args.argv)
    try:
        with run:
            trainer = Trainer(args.algorithm, acfg, tcfg, out, command=command)
            summary = trainer.train(resume=args.resume, progress=not args.quiet)
    except (CheckpointError, OutputError) as e:
        raise UserError(str(e)) from None
    s = summary
    print(
        f"{args.algorithm} ({args.preset}, seed {args.seed}): {trainer.step} env steps, {trainer.updates} updates, "
        f"{trainer.wall:.0f} s; clean N=1 over {s['episodes']} episodes: success {100 * s['success']['mean']:.1f}%, "
        f"return {s['reward']['mean']:.2f} {plus_minus(s['reward']['sem'])}, conflict steps {s['conflict_steps']['mean']:.2f}"
    )
    print(f"policy: {out / 'policy.safetensors'}")
    return 0


def _run_curad(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from agents.checkpoint import CheckpointError
    from agents.curad import CurAd
    from agents.curad_config import CURAD_PRESETS, CurAdConfig, stage_schedule

    if args.source is None:
        args.source = shipped_expert()
    source = load_checked(args.source, "--from")
    if "adversary" not in source.modules:
        raise UserError(f"--from {args.source}: curad adapts an action-robust policy (agent and adversary); this one has no adversary")
    attacker_path = args.attacker or nominal_ddpg()
    attacker = load_checked(attacker_path, "--attacker")
    try:
        run = RunDir(args.out, "curad", resume=args.resume, force=args.force, inputs=[args.source, attacker_path])
    except OutputError as e:
        raise UserError(str(e)) from None
    cfg = replace(CurAdConfig(seed=args.seed), **CURAD_PRESETS[args.preset])
    over = {k: v for k, v in (("eps0", args.eps0), ("deps", args.deps), ("eps_max", args.eps_max),
                              ("stop_threshold", args.stop_threshold), ("bellman_weight", args.bellman_weight),
                              ("data_flow", args.data_flow), ("explore_episodes", args.explore_episodes),
                              ("player_critic", args.player_critic), ("td_form", getattr(args, "td_form", None)),
                              ("expert_td", getattr(args, "expert_td", None)),
                              ("player_action", getattr(args, "player_action", None)),
                              ("stage_rule", getattr(args, "stage_rule", None)))
            if v is not None}  # fmt: skip
    if getattr(args, "as_written", False):
        from agents.curad_config import AS_WRITTEN

        over = {**AS_WRITTEN, **over}
    cfg = replace(cfg, **over)
    try:
        schedule = stage_schedule(cfg)
        runner = CurAd(
            source, attacker, cfg, args.out, command="certify " + " ".join(shlex.quote(a) for a in args.argv)
        )
    except ValueError as e:
        raise UserError(str(e)) from None
    out = Path(args.out)
    try:
        with run:
            log = runner.run(progress=not args.quiet, resume=run.resume)
    except (CheckpointError, OutputError) as e:
        raise UserError(str(e)) from None
    total = sum(e["wall_s"] for e in log)
    src = source.meta
    print(f"curad ({cfg.data_flow}, {args.preset}, seed {args.seed}) from {src.get('algorithm')} {src.get('variant') or ''} "
          f"alpha {src.get('alpha')}: {len(log)} of {len(schedule)} stages, eps {log[0]['eps']}..{log[-1]['eps']}, {total:.0f} s")  # fmt: skip
    for e in log:
        pol = e.get("policy") or {}
        sp = pol.get("spread") or {}
        extra = (f"  clean return {pol['clean_return']:.1f}  action range {max(sp['range_frac']):.2f}  {pol['verdict']}"
                 if pol else "")  # fmt: skip
        w1 = "  -   " if e["w1_loss"] is None else f"{e['w1_loss']:.4f}"
        print(f"  stage {e['stage']:2d}  eps {e['eps']:.2f}  W1 loss {w1}  beta {e['beta']:.4f}{extra}  {e['wall_s']:.0f} s")
    print(f"policy: {out / 'policy.safetensors'} (final stage); stage checkpoints and stage_log.json beside it")
    return 0


def _replace_option(argv: list[str], name: str, value: str) -> list[str]:
    """argv with the value of option `name` (spelled `name V` or `name=V`) replaced by `value`."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == name and i + 1 < len(argv):
            out += [name, value]
            i += 2
            continue
        out.append(f"{name}={value}" if argv[i].startswith(name + "=") else argv[i])
        i += 1
    return out


def _seed_argv(args: argparse.Namespace, seed: int, out: Path) -> list[str]:
    """The single-seed command of one seed: the user's arguments with --seeds/--jobs/--backend/
    --address/--out/--seed replaced, plus --resume where that seed's run exists unfinished."""
    drop = {"--seeds": 1, "--jobs": 1, "--backend": 1, "--address": 1, "--out": 1, "--seed": 1, "--resume": 0,
            "--force": 0}  # fmt: skip
    argv, i = [], 0
    while i < len(args.argv):
        a = args.argv[i]
        name = a.split("=", 1)[0]
        if name in drop:
            i += 1 + (drop[name] if "=" not in a else 0)
            continue
        argv.append(a)
        i += 1
    source = getattr(args, "source", None)
    if source is not None and (Path(source) / f"seed_{seed}" / "policy.safetensors").is_file():
        argv = _replace_option(argv, "--from", str(Path(source) / f"seed_{seed}"))  # seed s adapts seed s
    argv += ["--seed", str(seed), "--out", str(out), "--quiet"]
    if (out / ".certify-run.json").is_file():
        argv.append("--resume")
    return argv


def _run_seeds(args: argparse.Namespace) -> int:
    """One run per seed in --out/seed_<s>, each its own resumable run directory; a seed whose run
    has finished is not run again. The seeds are jobs of certify.runner.sweep's runner."""
    from certify.runner.sweep import MemoryStore, TrainJob, run_sweep
    from common.atomic_io import atomic_write_json
    from common.outputs import OUTPUT_MARKER, check_output_dir, read_marker

    if args.resume or args.force:
        raise UserError("--seeds resumes unfinished seeds by itself; --resume and --force apply to one run")
    out = Path(args.out)
    try:
        check_output_dir(out, "train-seeds", inputs=[args.source, args.attacker])
    except OutputError as e:
        raise UserError(str(e)) from None
    seeds = sorted(set(args.seeds))
    out.mkdir(parents=True, exist_ok=True)
    files = [f"seed_{s}/" for s in seeds] + ["seeds.json"]
    old = read_marker(out)
    atomic_write_json(out / OUTPUT_MARKER, {"format": "certify-rl/output", "kind": "train-seeds",
                                            "files": sorted(set(files) | set((old or {}).get("files", [])))})  # fmt: skip
    finished = [s for s in seeds if (out / f"seed_{s}" / "train_summary.json").is_file() and
                (out / f"seed_{s}" / "policy.safetensors").is_file()]  # fmt: skip
    jobs = [TrainJob(tuple(_seed_argv(args, s, out / f"seed_{s}")), str(out / f"seed_{s}")) for s in seeds
            if s not in finished]  # fmt: skip
    print(f"{len(seeds)} seeds, {len(finished)} finished already in {out}; training {len(jobs)}")
    results = run_sweep(jobs, MemoryStore(), backend=args.backend, workers=args.jobs, address=args.address,
                        desc=f"train {args.algorithm} seeds")  # fmt: skip
    failed = [f"{j.out} ({' '.join(r['error'])[:200]})" for j, r in zip(jobs, results, strict=True) if r["status"] != 0]
    doc = {}
    for s in seeds:
        p = out / f"seed_{s}" / "train_summary.json"
        doc[str(s)] = json.loads(p.read_text()) if p.is_file() else None
    atomic_write_json(out / "seeds.json", {"algorithm": args.algorithm, "seeds": doc})
    if failed:
        raise UserError(f"{len(failed)} seed run(s) failed: {', '.join(failed)} (rerun the same command to resume)")
    print(f"wrote {out}/seed_<s>/ and {out}/seeds.json")
    return 0
