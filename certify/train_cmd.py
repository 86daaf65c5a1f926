"""`certify train ddpg|ar`: train a policy with a preset, checkpointing as it goes."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from common.outputs import OutputError, RunDir

from .user_input import UserError, load_checked, nominal_ddpg


def run_train(args: argparse.Namespace) -> int:
    import torch

    from agents.checkpoint import CheckpointError
    from agents.trainer import Trainer, config_from_args

    torch.set_num_threads(1)  # same seed, same numbers; the env is the bottleneck anyway
    if args.algorithm == "curad":
        return _run_curad(args)
    if args.source is not None:
        raise UserError("--from applies to 'curad' only")
    if args.algorithm != "ar" and (args.alpha is not None or args.variant is not None):
        raise UserError("--alpha and --variant apply to 'ar' only")
    try:
        acfg, tcfg = config_from_args(args.algorithm, args.preset, args.seed, args.alpha, args.variant)
    except ValueError as e:
        raise UserError(str(e)) from None
    out = Path(args.out)
    if args.resume and args.force:
        raise UserError("--resume and --force exclude each other")
    try:
        run = RunDir(out, args.algorithm, resume=args.resume, force=args.force)
    except OutputError as e:
        raise UserError(str(e)) from None
    command = "certify " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if args.record_argv else args.command_line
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
        f"return {s['reward']['mean']:.2f} ± {s['reward']['sem']:.2f}, conflict steps {s['conflict_steps']['mean']:.2f}"
    )
    print(f"policy: {out / 'policy.safetensors'}")
    return 0


def _run_curad(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from agents.curad import CURAD_PRESETS, CurAd, CurAdConfig, stage_schedule

    if args.source is None:
        raise UserError("curad needs --from CKPT (the action-robust policy to adapt)")
    if args.resume:
        raise UserError("curad runs are stage-checkpointed but cannot resume mid-stage; start a new --out")
    source = load_checked(args.source, "--from")
    attacker_path = args.attacker or nominal_ddpg()
    attacker = load_checked(attacker_path, "--attacker")
    try:
        run = RunDir(args.out, "curad", force=args.force, inputs=[args.source, attacker_path])
    except OutputError as e:
        raise UserError(str(e)) from None
    cfg = replace(CurAdConfig(seed=args.seed), **CURAD_PRESETS[args.preset])
    over = {k: v for k, v in (("eps0", args.eps0), ("deps", args.deps), ("eps_max", args.eps_max),
                              ("stop_threshold", args.stop_threshold), ("bellman_weight", args.bellman_weight))
            if v is not None}  # fmt: skip
    cfg = replace(cfg, **over)
    try:
        schedule = stage_schedule(cfg)
        runner = CurAd(
            source, attacker, cfg, args.out, command="certify " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        )
    except ValueError as e:
        raise UserError(str(e)) from None
    out = Path(args.out)
    try:
        with run:
            log = runner.run(progress=not args.quiet)
    except OutputError as e:
        raise UserError(str(e)) from None
    total = sum(e["wall_s"] for e in log)
    print(
        f"curad ({args.preset}, seed {args.seed}): {len(log)} of {len(schedule)} stages, eps {log[0]['eps']}..{log[-1]['eps']}, {total:.0f} s"
    )
    for e in log:
        print(
            f"  stage {e['stage']:2d}  eps {e['eps']:.2f}  W1 loss {e['w1_loss']:.4f}  beta {e['beta']:.4f}  {e['wall_s']:.0f} s"
        )
    print(f"policy: {out / 'policy.safetensors'} (final stage); stage checkpoints and stage_log.json beside it")
    return 0
