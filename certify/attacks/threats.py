"""Threat models as objects: one spec string each (`kind:budget`), parsed once at the edge.

Observation threats (need the victim's networks; ball ε·σ_victim): random, mad, critic, sarsa
(PGD against a Robust-Sarsa Q^π learned from the victim's rollouts: no access to its critic;
agents/robust_sarsa.py), adversary (the learned optimal attack: a DDPG agent whose action is the
perturbation; agents/learned_adversary.py), and transfer (the paper's PGD through the nominal DDPG). GNSS threats (physical, in envs/): fixed
(a bias of norm β = budget, random direction per episode), fixed-search (a bias of norm β, its
direction searched per episode: certify/attacks/gnss_search.py), varying-search (any bias sequence
with norm ≤ β at every step, searched per episode over piecewise-linear sequences; with
`:rate=R:acc=A` inside the luring attack's kind of rate and acceleration caps too), gradient-search
(varying-search's answer refined by gradient through the torch port of the closed loop:
certify/attacks/gnss_gradient.py; opt-in, slow, and so far no stronger), dynamic (the luring attack with its
own norm, rate and acceleration caps; it takes no budget) and spoofer (the learned GNSS spoofer:
a DDPG agent commanding the bias rate under the dynamic attack's rate and acceleration caps, norm
≤ budget; agents/learned_spoofer.py). `clean` is no attack.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

OBSERVATION = ("random", "mad", "critic", "sarsa", "adversary", "transfer")
LEARNED = ("sarsa", "adversary", "spoofer")  # trained per (victim weights, budget) and cached
GNSS = ("fixed", "fixed-search", "varying-search", "sequence-search", "gradient-search", "dynamic", "spoofer")
# GNSS biases searched per episode (certify.attacks.gnss_search; sequence-search: gnss_sequence;
# gradient-search: gnss_gradient): per-episode oracles that re-fly the scored episode
SEARCHED = ("fixed-search", "varying-search", "sequence-search", "gradient-search")
KINDS = ("clean", *OBSERVATION, *GNSS)
ATTACKS = KINDS[1:]  # every threat (`certify attack`'s default)
WRAPPED = (*OBSERVATION, "spoofer")  # the threats whose wrapper() builds the env wrapper (the others are envs')
SUITE_DEFAULT = ("random", "mad", "critic", "transfer", "fixed", "varying-search", "dynamic")  # report, compare (varying-search starts from fixed-search's answer: at least as strong); learned ones train
# two more spellings the certificate's conditions use: `noise` (the receiver's noise alone: the
# monitor's false-alarm condition) and `pgd:ε` (the paper's name of the transfer PGD: the report's
# and the forgetting experiment's attacked conditions, computed exactly as transfer:ε)
CONDITION_KINDS = (*KINDS, "noise", "pgd")
NO_BUDGET = ("clean", "dynamic", "noise")
# the caps a searched sequence may take after its budget (`varying-search:1:rate=1.2:acc=0.85`, the
# luring attack's conventions: Euclidean norms, units/s and units/s²; a constant bias is in every set)
CAPS = {"varying-search": ("rate", "acc"), "sequence-search": ("rate", "acc", "flights"), "gradient-search": ("rate",)}
# sequence-search's effort (flights per episode; not a cap of the threat set: a larger one searches
# the same set longer), spelled like a cap so that the spec names the number it was run with
DEFAULT_FLIGHTS = 2400
# A GNSS threat counts within budget B when the offset it applies has norm <= B at every step:
# fixed, fixed-search, varying-search, gradient-search and spoofer apply their bias alone (no receiver noise: for
# the spoofer excluded by construction, agents.learned_spoofer.spoofing_wrapper), of norm <= their
# budget; the dynamic luring attack (the paper's, with its receiver noise σ = 0.05 on top of a
# bias of norm <= 8, envs.spoofing.DynamicLuringAttack) counts from budget 8 up, its noise stated
# outside the attacker's budget (Gaussian noise lies in no finite one)
DYNAMIC_NORM_CAP = 8.0


@dataclass(frozen=True)
class Threat:
    """One threat model: its kind and budget (ε in the victim's σ units for an observation
    threat, the bias norm β for fixed and spoofer). `spec()` and `parse()` round-trip; results are
    keyed by the spec."""

    kind: str
    budget: float = 0.0
    rate: float | None = None  # varying-search, gradient-search: the bias's rate cap (units/s)
    accel: float | None = None  # varying-search: its acceleration cap (units/s²)
    flights: int | None = None  # sequence-search: its effort, flights per episode (None: DEFAULT_FLIGHTS)

    def spec(self) -> str:
        if self.kind in NO_BUDGET:
            return self.kind
        return f"{self.kind}:{self.budget:g}{self.caps()}"

    def caps(self) -> str:
        """The caps as a spec spells them after the budget (`:rate=1.2:acc=0.85`; '' for none)."""
        return "".join(f":{k}={v:g}" for k, v in (("rate", self.rate), ("acc", self.accel), ("flights", self.flights))
                       if v is not None)  # fmt: skip

    @staticmethod
    def parse(text: str) -> Threat:
        kind, sep, rest = text.strip().partition(":")
        if kind not in CONDITION_KINDS:
            raise ValueError(f"unknown threat {text!r}; choose from {', '.join(CONDITION_KINDS)} (kind:budget)")
        if kind in NO_BUDGET:
            if sep:
                raise ValueError(f"{kind} takes no budget, got {text!r}")
            return Threat(kind)
        head, *caps = rest.split(":")
        try:
            b = float(head)
        except ValueError:
            raise ValueError(f"{text!r} needs a numeric budget, e.g. {kind}:1") from None
        if not (math.isfinite(b) and 0 <= b <= 100):
            raise ValueError(f"the budget in {text!r} must be in [0, 100]")
        allowed = CAPS.get(kind, ())
        got: dict[str, float] = {}
        for cap in caps:
            name, eq, value = cap.partition("=")
            if name not in allowed or not eq or name in got:
                hint = f"{kind} takes {' and '.join(f'{c}=' for c in allowed)} after its budget" if allowed else \
                    f"{kind} takes only a budget"  # fmt: skip
                raise ValueError(f"{text!r}: {hint}, e.g. varying-search:1:rate=1.2:acc=0.85")
            try:
                got[name] = float(value)
            except ValueError:
                raise ValueError(f"{text!r}: {name}= needs a number") from None
            if not (math.isfinite(got[name]) and 0 <= got[name] <= 1e6):
                raise ValueError(f"{text!r}: {name}= must be a finite number >= 0")
            if name == "flights" and not (got[name] >= 1 and got[name] == int(got[name])):
                raise ValueError(f"{text!r}: flights= must be a whole number >= 1")
        flights = int(got["flights"]) if "flights" in got else None
        return Threat(kind, b, got.get("rate"), got.get("acc"), flights)

    @staticmethod
    def suite_entry(entry: str, budget: float) -> Threat:
        """The threat a suite entry (`certify attack --threats`: a kind, or a searched kind with its
        caps, `varying-search:rate=1.2:acc=0.85`) runs at `budget`."""
        name, sep, caps = entry.strip().partition(":")
        if name in NO_BUDGET:
            return Threat.parse(entry)
        return Threat.parse(f"{name}:{budget:g}" + (f":{caps}" if sep else ""))

    @property
    def attacker_model(self) -> str:
        """'oracle' for a searched threat (it re-flies the scored episode, the scenario known, and
        keeps the worst flight: what a policy must survive under the threat, not what a spoofer
        without that simulator can do online), 'causal' for every other (it acts online, from
        what it has seen so far, never re-flying the scored episode)."""
        return "oracle" if self.kind in SEARCHED else "causal"

    def counts_within(self, budget: float) -> bool:
        """Whether this threat lies within budget `budget` of its kind's units: its own budget,
        or for the dynamic attack its norm cap (it takes no budget but is no smaller attack)."""
        if self.kind == "dynamic":
            return DYNAMIC_NORM_CAP <= budget
        return self.budget <= budget

    @property
    def env_attack(self) -> tuple[str, float]:
        """(envs attack name, bias) of the physical part."""
        if self.kind in SEARCHED:  # never silently clean: its bias is searched per episode
            raise ValueError(f"{self.kind} has no fixed envs attack: its bias is searched per episode "
                             "(certify.attacks.gnss_search)")  # fmt: skip
        return (self.kind, self.budget) if self.kind in ("fixed", "dynamic", "noise") else ("none", 0.0)

    def wrapper(self, victim, nominal=None, seed: int = 0, learned=None):
        """The wrapper for a vector env of an observation threat or the learned spoofer, or None
        for the other GNSS threats (envs applies those). `learned`: the learned threat's model
        (sarsa: its Q^π; adversary, spoofer: its actor)."""
        if self.kind == "spoofer":
            if learned is None and self.budget > 0:
                raise ValueError("the spoofer threat needs its learned model (certify attack trains and caches it)")
            from agents.learned_spoofer import spoofing_wrapper

            return spoofing_wrapper(learned, self.budget)
        if self.kind not in (*OBSERVATION, "pgd"):
            return None
        from agents import obs_attacks as oa

        if self.kind in ("transfer", "pgd"):  # the paper's PGD (pgd:ε is its name in the certificate)
            if nominal is None:
                raise ValueError("the transfer threat needs the nominal model")
            from agents.pgd import PGDObservations

            sigma = nominal.normalizer.std.numpy()
            return lambda env: PGDObservations(env, nominal.actor, nominal.critic, self.budget, sigma, seed=seed)
        if self.kind in LEARNED and learned is None:
            raise ValueError(f"the {self.kind} threat needs its learned model (certify attack trains and caches it)")
        if self.kind == "sarsa":
            from agents.robust_sarsa import SarsaPGD

            attack = SarsaPGD(self.budget, learned)
        elif self.kind == "adversary":
            from agents.learned_adversary import LearnedPerturbation

            attack = LearnedPerturbation(self.budget, learned)
        else:
            attack = {"random": oa.RandomNoise, "mad": oa.MaximalActionDifference, "critic": oa.CriticPGD}[self.kind](
                self.budget)  # fmt: skip
        return lambda env: oa.ObservationAttack(env, attack, victim, seed=seed)


def distinct(specs) -> list[str]:
    """The canonical specs of `specs` (strings or Threats), refusing one threat named twice in two
    spellings (fixed:1 and fixed:1.0 would run the same condition twice, and a table pooling
    them would count its episodes twice: an error bar √2 too small)."""
    seen: dict[str, str] = {}
    for s in specs:
        text = s.spec() if isinstance(s, Threat) else str(s)
        canon = Threat.parse("clean" if text == "none" else text).spec()  # a sweep's none is clean
        if canon in seen:
            raise ValueError(f"{seen[canon]!r} and {text!r} name the same threat ({canon}); give it once")
        seen[canon] = text
    return list(seen)


def load_learned(kind: str, side, victim):
    """The cached model of a learned threat (`kind` in LEARNED) for this victim, from its sidecar
    (refused unless it was trained on the victim's weights and its bytes match their hash)."""
    from pathlib import Path

    if kind == "sarsa":
        from agents.robust_sarsa import load
    elif kind == "adversary":
        from agents.learned_adversary import load
    elif kind == "spoofer":
        from agents.learned_spoofer import load
    else:
        raise ValueError(f"{kind!r} is not a learned threat")
    return load(Path(side), victim)
