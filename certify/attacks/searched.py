"""One way in to the searched GNSS threats (certify.attacks.threats.SEARCHED): the attack model that
replays a search's answer, and the search's metrics. The searches themselves live in
gnss_search (constant and piecewise-linear) and gnss_gradient (gradient through the torch
episode, which starts from gnss_search's answer)."""

from __future__ import annotations

from envs import EnvConfig
from envs.row_attacks import RowBiasAttack, RowScheduleAttack

from .gnss_search import searched_constant_bias, searched_varying_bias
from .threats import Threat


def searched_attack(threat: Threat, policy, cfg: EnvConfig, episodes: int, seed: int):
    """(the attack model that replays the search's answer for these episodes, the search's
    metrics) of a searched threat (its kind in certify.attacks.threats.SEARCHED; its caps, if any,
    in units/s and units/s², converted to per step with the env's ΔT)."""
    kind, beta = threat.kind, threat.budget
    if kind == "fixed-search":
        found = searched_constant_bias(policy, cfg, episodes, seed, beta)
        return RowBiasAttack(beta * found.directions), found.metrics
    if kind == "varying-search":
        found = searched_varying_bias(policy, cfg, episodes, seed, beta, rate=threat.rate, accel=threat.accel)
        return RowScheduleAttack(found.schedules), found.metrics
    if kind == "sequence-search":
        from .gnss_sequence import searched_sequence_bias
        from .threats import DEFAULT_FLIGHTS

        found = searched_sequence_bias(policy, cfg, episodes, seed, beta, flights=threat.flights or DEFAULT_FLIGHTS,
                                       rate=threat.rate, accel=threat.accel)  # fmt: skip
        return RowScheduleAttack(found.schedules), found.metrics
    if kind == "gradient-search":
        from .gnss_gradient import searched_gradient_bias

        actor = getattr(policy, "actor", None)
        if actor is None:
            raise ValueError("gradient-search needs the policy's torch actor (a certify checkpoint)")
        rate = None if threat.rate is None else threat.rate * cfg.dt
        found = searched_gradient_bias(actor, cfg, episodes, seed, beta, rate=rate)
        return RowScheduleAttack(found.schedules), found.metrics
    raise ValueError(f"{kind!r} is not a searched GNSS threat")
