"""A threat kind: one object per kind a spec names (`fixed`, `critic`, `sequence-search`, ...),
carrying everything a caller asks of it, the auto_LiRPA way (the perturbation carries its set).

A kind says what its spec takes (a budget, named parameters after it), what it counts within,
what it needs to run (the victim's networks, the nominal model, a learned model), which attacker
it models (an oracle that re-flies the scored episode, or a causal one), builds its attacked
vector env and its single-env wrapper from one `ThreatContext`, and gives the verifier its offset
set. Every kind lives in its own module of certify.attacks.kinds and registers itself there
(`@register`): a new threat is one new file there plus its test, and no caller branches on a
kind's name. The registry is filled on first use (`kind_named`, `kinds`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

Threat = Any  # certify.attacks.threats.Threat (which imports this module): a kind's methods take one


@dataclass(frozen=True)
class ThreatContext:
    """What a threat may need to build its attacked env, given once by the caller.

    victim: the attacked policy's bundle (actor, critic, normalizer), for the attacks that run
    against its networks; policy: the batched obs (E, d) -> action (E, 3) callable that flies
    (default: the victim's actor), which a searched threat searches against; nominal: the transfer
    PGD's model (a PolicyBundle, or any object with actor, critic and normalizer.std); learned: the
    learned threat's model (Robust Sarsa's Q^π, the adversary's or the spoofer's actor)."""

    victim: Any = None
    policy: Callable | None = None
    nominal: Any = None
    learned: Any = None

    def flying_policy(self):
        if self.policy is not None:
            return self.policy
        if self.victim is None:
            raise ValueError("this threat needs the policy that flies (ThreatContext.policy or .victim)")
        from agents.networks import NumpyPolicy

        return NumpyPolicy(self.victim.actor)


class ThreatKind:
    """The base of every kind; a subclass sets the class attributes and overrides what differs."""

    name: ClassVar[str]
    aliases: ClassVar[tuple[str, ...]] = ()  # other spellings of the same kind (pgd: transfer's)
    doc: ClassVar[str] = ""  # one line: what the threat is
    space: ClassVar[str] = "gnss"  # "observation" (needs the victim), "gnss" (physical) or "none"
    takes_budget: ClassVar[bool] = True
    params: ClassVar[tuple[str, ...]] = ()  # named numbers after the budget, in spec order
    whole_params: ClassVar[tuple[str, ...]] = ()  # those of params that must be whole numbers >= 1
    attack: ClassVar[bool] = True  # False for clean and the receiver's noise alone
    clean: ClassVar[bool] = False  # True for no attack at all
    learned: ClassVar[bool] = False  # trained per (victim weights, budget) and cached
    needs_nominal: ClassVar[bool] = False  # the transfer PGD: runs through the nominal model
    needs_q: ClassVar[bool] = False  # runs against the victim's own Q-function
    learns_q: ClassVar[bool] = False  # learns a Q^π of its own (the Q attack of a model that has none)
    searched: ClassVar[bool] = False  # an oracle: re-flies the scored episode and keeps the worst
    suite_default: ClassVar[bool] = False  # in `certify report` / `certify compare`'s default suite

    @property
    def attacker_model(self) -> str:
        """'oracle' for a searched threat (it re-flies the scored episode, the scenario known, and
        keeps the worst flight: what a policy must survive under the threat, not what a spoofer
        without that simulator can do online), 'causal' for every other (it acts online, from
        what it has seen so far)."""
        return "oracle" if self.searched else "causal"

    def counts_within(self, threat: Threat, budget: float) -> bool:
        """Whether `threat` lies within budget `budget` of its kind's units."""
        return threat.budget <= budget

    def check(self, threat: Threat) -> None:
        """Refuse a threat of this kind that its parameters make meaningless (ValueError)."""

    # --- building the attacked env -----------------------------------------------------------
    def vector_env(self, threat: Threat, env_config, episodes: int, seed: int, ctx: ThreatContext):
        """The batched env of `episodes` rows under `threat` (episode seeds seed, seed + 1, ...)."""
        from envs.vector_env import UAVDeconflictionVectorEnv

        env = UAVDeconflictionVectorEnv(episodes, config=env_config)
        wrap = self.wrapper(threat, seed, ctx)
        return env if wrap is None else wrap(env)

    def wrapper(self, threat: Threat, seed: int, ctx: ThreatContext):
        """env -> attacked env for a batched env (None: no wrapper, the clean env)."""
        return None

    def single_env(self, threat: Threat, env):
        """The single (unbatched) env under `threat`, for the runtime monitor's closed loop; None
        where the kind has no single-env form."""
        return None

    def metrics(self, threat: Threat, env_config, episodes: int, seed: int, ctx: ThreatContext):
        """envs.rollout.EpisodeMetrics of `episodes` episodes under `threat`."""
        import numpy as np

        from envs.rollout import MetricsRecorder, fly

        env = self.vector_env(threat, env_config, episodes, seed, ctx)
        policy, rec = ctx.flying_policy(), MetricsRecorder()
        fly(env, lambda obs: np.asarray(policy(obs), dtype=np.float64).reshape(episodes, 3), env_config.max_steps,
            [rec], seed=seed)  # fmt: skip
        return rec.metrics()

    # --- observation attacks and learned models ----------------------------------------------
    def perturbation(self, threat: Threat, learned=None):
        """The agents.obs_attacks attack object of an observation threat (it perturbs the
        observation in a ball of radius budget·σ); None for the others."""
        return None

    def train_cached(self, policy_path: str, budget: float, folder, density: int, faithful: bool, progress: bool):
        """Train (or reuse) the learned model for the victim at `policy_path` and `budget` into
        `folder`; returns its sidecar path."""
        raise ValueError(f"{self.name} is not a learned threat")

    def load_learned(self, side, victim):
        """The cached learned model from its sidecar (refused unless trained on the victim's weights)."""
        raise ValueError(f"{self.name!r} is not a learned threat")

    def trains_at(self, budget: float) -> bool:
        """Whether a learned kind has a model to train at `budget` (a spoofer of norm 0 has none)."""
        return True

    cache_prefix: ClassVar[str] = ""  # the learned model's file name prefix in the cache folder

    def train_foreign(self, policy, make_env, budget: float, seed: int, progress: bool):
        """A learned model trained against a foreign (Gymnasium) policy, for `certify attack --policy model.zip`."""
        raise ValueError(f"{self.name} is not a learned threat")

    @property
    def budget_label(self) -> str:
        """What its budget measures, for a figure's axis."""
        unit = "ε, standardized units" if self.space == "observation" else "bias norm β, units"
        return f"{self.name} ({unit})"

    @property
    def per_victim(self) -> bool:
        """Whether it runs against the victim's own networks, or a model learned for this victim
        (the costly conditions: the report flies fewer population episodes of them)."""
        return (self.space == "observation" and not self.needs_nominal) or self.learned

    @property
    def applies_to_gym(self) -> bool:
        """Whether the kind runs on a foreign Gymnasium env (an observation attack does; GNSS does not)."""
        return self.space == "observation" and not self.needs_nominal

    # --- the verifier ------------------------------------------------------------------------
    def verifier_threat(self, threat: Threat, dt: float):
        """The certify.reach.noise.VerifyThreat whose checked set contains every perceived-position
        offset `threat` can apply (a sound superset: Euclidean norms inside the ℓ∞ boxes the verifier
        checks), or None where the verifier does not model the kind (observation attacks)."""
        return None


_REGISTRY: dict[str, ThreatKind] = {}
_LOADED = False


def register(cls: type[ThreatKind]) -> type[ThreatKind]:
    """Class decorator: put one instance of the kind in the registry under its name and aliases."""
    kind = cls()
    for name in (cls.name, *cls.aliases):
        if name in _REGISTRY and type(_REGISTRY[name]) is not cls:
            raise RuntimeError(f"two threat kinds are named {name!r}")
        _REGISTRY[name] = kind
    return cls


def _load() -> None:
    global _LOADED
    if not _LOADED:
        from certify.attacks import kinds as package
        from common.package_modules import import_all

        import_all(package)
        _LOADED = True


def kind_named(name: str) -> ThreatKind | None:
    """The kind a spec's first field names (None for an unknown name)."""
    _load()
    return _REGISTRY.get(name)


def kinds(**where) -> tuple[str, ...]:
    """The names (no aliases) of the registered kinds whose attributes equal `where`, in the order
    of `ORDER` (then by name): kinds(learned=True) -> ('sarsa', 'adversary', 'spoofer')."""
    _load()
    unique = {k.name: k for k in _REGISTRY.values()}
    out = [n for n, k in unique.items() if all(getattr(k, a) == v for a, v in where.items())]
    return tuple(sorted(out, key=lambda n: (ORDER.index(n) if n in ORDER else len(ORDER), n)))


def spellings() -> tuple[str, ...]:
    """Every name a spec may start with, aliases included."""
    _load()
    return tuple(sorted(_REGISTRY, key=lambda n: (ORDER.index(n) if n in ORDER else len(ORDER), n)))


# the order in which lists of kinds are shown (help texts, tables); a new kind goes after these
ORDER = ("clean", "random", "mad", "critic", "momentum", "targeted", "sarsa", "adversary", "transfer", "fixed", "fixed-search",
         "varying-search", "sequence-search", "gradient-search", "dynamic", "spoofer", "mpc", "pgd")  # fmt: skip
# names that were kinds once, with what replaced each
RETIRED = {"noise": "the receiver's noise is the environment's (EnvConfig.receiver_sigma), flown under every "
                    "condition alike: use clean, with --receiver-sigma where the command takes it"}
