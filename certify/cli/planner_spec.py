"""`--policy ifds[:ρ0,σ0,θ]`: the IFDS planner with fixed parameters (envs.IFDSPlanner; default
1,1.5,1.5) as a policy, for `certify verify`, which needs only an actor: the monitor's fallback
verified as it flies (with `--planner-margin`, its field's margin). An existing path of that
name is a checkpoint, as always."""

from __future__ import annotations

import math
from pathlib import Path

from certify.user_input import UserError

DEFAULT = (1.0, 1.5, 1.5)


def planner_params(spec) -> tuple[float, float, float] | None:
    """The planner's (ρ0, σ0, θ) that `spec` names, or None where it names a checkpoint."""
    if spec is None or Path(str(spec)).exists():
        return None
    text = str(spec)
    if text == "ifds":
        return DEFAULT
    if not text.startswith("ifds:"):
        return None
    try:
        vals = tuple(float(v) for v in text[5:].split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise UserError(f"--policy {text}: the IFDS planner takes ifds:ρ0,σ0,θ (3 numbers), e.g. ifds:2,3,1.5")
    return vals  # type: ignore[return-value]


def planner_actor(params: tuple[float, float, float], cfg):
    """The constant actor (agents.fixed_action.constant_actor) that flies the planner's parameters
    in the env `cfg` (each refused in one line outside the env's [action_low, action_high])."""
    from agents.fixed_action import constant_actor
    from envs.uav_env import params_to_action

    for name, v in zip(("ρ0", "σ0", "θ"), params, strict=True):
        if not cfg.action_low <= v <= cfg.action_high:
            raise UserError(f"--policy ifds: {name} = {v:g} lies outside the env's [{cfg.action_low:g}, {cfg.action_high:g}]")
    return constant_actor([params_to_action(v, cfg) for v in params], cfg.obs_dim)
