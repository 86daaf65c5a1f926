"""Action-targeted PGD (agents.targeted_pgd): the victim's action pulled toward a target of its
action box (each output free, low, high, or opposite to the clean action), the target chosen by
rollouts on episodes disjoint from the evaluation; needs no Q-function."""

from __future__ import annotations

from certify.attacks.kind import register

from .observation import LearnedPerturbationKind


@register
class Targeted(LearnedPerturbationKind):
    name = "targeted"
    doc = "momentum PGD pulling the action toward a target chosen by rollouts on other episodes"
    cache_prefix = "targeted-"
    description = "the targeted attack's target search"
    agent_module, config_name, attack_name = "agents.targeted_pgd", "TargetedConfig", "TargetedPGD"
    suite_default = False  # a minute or two of search per budget

    def train_foreign(self, policy, make_env, budget, seed, progress):
        from agents.learned_cache import TRAIN_SEED

        m = self._agent()  # searched on episodes above every evaluation seed, whatever the evaluation's seed
        return m.train(policy, make_env, budget, m.TargetedConfig(seed=TRAIN_SEED + int(seed)), progress)
