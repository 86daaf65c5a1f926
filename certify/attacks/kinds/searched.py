"""The searched GNSS threats: per-episode oracles that re-fly the scored episode (its scenario
known) under candidate biases and keep the worst (certify.attacks.gnss_search, gnss_sequence,
gnss_gradient). Each counts within its budget β (||b_t|| <= β at every step, Euclidean); the caps
after the budget (`:rate=R` units/s, `:acc=A` units/s²) narrow the set to the luring attack's kind.
A searched threat's episodes are what the search picked for these very episodes (same seeds)."""

from __future__ import annotations

from typing import ClassVar

from certify.attacks.kind import ThreatKind, register

# sequence-search's effort (flights per episode; not a cap of the threat set: a larger one searches
# the same set longer), spelled like a cap so that the spec names the number it was run with
DEFAULT_FLIGHTS = 2400


class SearchedBias(ThreatKind):
    """A searched bias: `search` gives (the attack model replaying its answer, the search's metrics)."""

    searched = True
    rate_cap: ClassVar[bool] = True  # the kind's set may take `:rate=` (constant biases are rate 0)

    def search(self, threat, policy, env_config, episodes: int, seed: int):
        raise NotImplementedError

    def vector_env(self, threat, env_config, episodes, seed, ctx):
        from envs.spoofing import VectorSpoofingWrapper
        from envs.vector_env import UAVDeconflictionVectorEnv

        model, _ = self.search(threat, ctx.flying_policy(), env_config, episodes, seed)
        return VectorSpoofingWrapper(UAVDeconflictionVectorEnv(episodes, config=env_config), model)

    def metrics(self, threat, env_config, episodes, seed, ctx):
        return self.search(threat, ctx.flying_policy(), env_config, episodes, seed)[1]  # already flown

    def verifier_threat(self, threat, dt):
        from certify.reach.noise import VerifyThreat

        # ||b_t||_2 <= β and ||b_t - b_(t-1)||_2 <= R·dt inside the ℓ∞ boxes; the acceleration cap
        # only narrows the set (a superset is sound)
        rate = threat.param("rate")
        return VerifyThreat(threat.budget, None if rate is None else rate * dt)


@register
class FixedSearch(SearchedBias):
    name = "fixed-search"
    doc = "a constant bias of norm β, its direction searched per episode"

    def search(self, threat, policy, env_config, episodes, seed):
        from certify.attacks.gnss_search import searched_constant_bias
        from envs.row_attacks import RowBiasAttack

        found = searched_constant_bias(policy, env_config, episodes, seed, threat.budget)
        return RowBiasAttack(threat.budget * found.directions), found.metrics

    def verifier_threat(self, threat, dt):
        from certify.reach.noise import VerifyThreat

        return VerifyThreat(threat.budget, 0.0)


@register
class VaryingSearch(SearchedBias):
    name = "varying-search"
    doc = "any bias sequence of norm ≤ β, searched over piecewise-linear sequences"
    params = ("rate", "acc")
    suite_default = True  # starts from fixed-search's answer: at least as strong

    def search(self, threat, policy, env_config, episodes, seed):
        from certify.attacks.gnss_search import searched_varying_bias
        from envs.row_attacks import RowScheduleAttack

        found = searched_varying_bias(policy, env_config, episodes, seed, threat.budget, rate=threat.param("rate"),
                                      accel=threat.param("acc"))  # fmt: skip
        return RowScheduleAttack(found.schedules), found.metrics


@register
class SequenceSearch(SearchedBias):
    name = "sequence-search"
    doc = "any bias sequence of norm ≤ β, searched step by step ((1+λ) bumps)"
    params = ("rate", "acc", "flights")
    whole_params = ("flights",)

    def search(self, threat, policy, env_config, episodes, seed):
        from certify.attacks.gnss_sequence import searched_sequence_bias
        from envs.row_attacks import RowScheduleAttack

        flights = int(threat.param("flights") or DEFAULT_FLIGHTS)
        found = searched_sequence_bias(policy, env_config, episodes, seed, threat.budget, flights=flights,
                                       rate=threat.param("rate"), accel=threat.param("acc"))  # fmt: skip
        return RowScheduleAttack(found.schedules), found.metrics


@register
class GradientSearch(SearchedBias):
    name = "gradient-search"
    doc = "varying-search's answer refined by gradient through the torch closed loop (slow)"
    params = ("rate",)

    def search(self, threat, policy, env_config, episodes, seed):
        from certify.attacks.gnss_gradient import searched_gradient_bias
        from envs.row_attacks import RowScheduleAttack

        actor = getattr(policy, "actor", None)
        if actor is None:
            raise ValueError("gradient-search needs the policy's torch actor (a certify checkpoint)")
        rate = threat.param("rate")
        found = searched_gradient_bias(actor, env_config, episodes, seed, threat.budget,
                                       rate=None if rate is None else rate * env_config.dt)  # fmt: skip
        return RowScheduleAttack(found.schedules), found.metrics
