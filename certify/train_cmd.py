"""`certify train ddpg|ar`: train a policy with a preset, checkpointing as it goes."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from .cli import UserError


def run_train(args: argparse.Namespace) -> int:
    import torch

    from agents.checkpoint import CheckpointError
    from agents.trainer import Trainer, config_from_args

    torch.set_num_threads(1)  # same seed, same numbers; the env is the bottleneck anyway
    if args.algorithm == "ddpg" and (args.alpha is not None or args.variant is not None):
        raise UserError("--alpha and --variant apply to 'ar' only")
    try:
        acfg, tcfg = config_from_args(args.algorithm, args.preset, args.seed, args.alpha, args.variant)
    except ValueError as e:
        raise UserError(str(e)) from None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a directory")
    if (out / "train_state.json").exists() and not args.resume:
        raise UserError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    command = "certify " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if args.record_argv else args.command_line
    trainer = Trainer(args.algorithm, acfg, tcfg, out, command=command)
    try:
        summary = trainer.train(resume=args.resume, progress=not args.quiet)
    except CheckpointError as e:
        raise UserError(str(e)) from None
    s = summary
    print(
        f"{args.algorithm} ({args.preset}, seed {args.seed}): {trainer.step} env steps, {trainer.updates} updates, "
        f"{trainer.wall:.0f} s; clean N=1 over {s['episodes']} episodes: success {100 * s['success']['mean']:.1f}%, "
        f"return {s['reward']['mean']:.2f} ± {s['reward']['sem']:.2f}, conflict steps {s['conflict_steps']['mean']:.2f}"
    )
    print(f"policy: {out / 'policy.safetensors'}")
    return 0
