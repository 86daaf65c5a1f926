"""One way in to the searched GNSS threats (certify.attacks.threats.SEARCHED): the attack model that
replays a search's answer, and the search's metrics. The searches themselves live in
gnss_search (constant and piecewise-linear) and gnss_gradient (gradient through the torch
episode, which starts from gnss_search's answer)."""

from __future__ import annotations

from envs import EnvConfig
from envs.row_attacks import RowBiasAttack, RowScheduleAttack

from .gnss_search import searched_constant_bias, searched_varying_bias


def searched_attack(kind: str, policy, cfg: EnvConfig, episodes: int, seed: int, beta: float):
    """(the attack model that replays the search's answer for these episodes, the search's
    metrics) of a searched threat kind (certify.attacks.threats.SEARCHED)."""
    if kind == "fixed-search":
        found = searched_constant_bias(policy, cfg, episodes, seed, beta)
        return RowBiasAttack(beta * found.directions), found.metrics
    if kind == "varying-search":
        found = searched_varying_bias(policy, cfg, episodes, seed, beta)
        return RowScheduleAttack(found.schedules), found.metrics
    if kind == "gradient-search":
        from .gnss_gradient import searched_gradient_bias

        actor = getattr(policy, "actor", None)
        if actor is None:
            raise ValueError("gradient-search needs the policy's torch actor (a certify checkpoint)")
        found = searched_gradient_bias(actor, cfg, episodes, seed, beta)
        return RowScheduleAttack(found.schedules), found.metrics
    raise ValueError(f"{kind!r} is not a searched GNSS threat")
