"""What every command shares: the one-line user error, checked policy loading, and where the
shipped policies are (no command module imports the CLI: the CLI imports them)."""

from __future__ import annotations

import os
from pathlib import Path


class UserError(Exception):
    """A problem with the user's input: reported in one line, exit status 2."""


def shipped_policies() -> Path:
    """The folder of the shipped policies: $CERTIFY_POLICIES if set, else `policies/` of the source
    tree this package runs from (an editable install or a checkout). A non-editable install has
    no shipped policies; commands then need --policy, or CERTIFY_POLICIES pointing at a copy."""
    env = os.environ.get("CERTIFY_POLICIES")
    return Path(env) if env else Path(__file__).resolve().parents[1] / "policies"


def shipped(name: str) -> Path:
    p = shipped_policies() / name
    if not (p / "policy.safetensors").is_file():
        raise UserError(f"shipped policy {name!r} not found under {shipped_policies()}; pass a checkpoint path "
                        "or set CERTIFY_POLICIES to the folder of the shipped policies")  # fmt: skip
    return p


def nominal_ddpg() -> Path:
    """The paper's nominal policy: the PGD attacker and the TD reference."""
    return shipped("ddpg")


def shipped_expert() -> Path:
    """CurAd's default source (Appendix B): the α = 0.1 mixed-Nash action-robust policy, SGLD-trained."""
    return shipped("mne_alpha0.1")


def load_checked(path, label: str = ""):
    """load_policy, with a bad file turned into a one-line UserError (prefixed by `label`)."""
    from agents.checkpoint import CheckpointError, load_policy

    try:
        return load_policy(path)
    except CheckpointError as e:
        raise UserError(f"{label}: {e}" if label else str(e)) from None
