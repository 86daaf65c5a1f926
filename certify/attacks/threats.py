"""Threat models as values: one spec string each (`kind:budget[:name=value...]`), parsed once at
the edge. What a kind is and does lives in its own module of certify.attacks.kinds (registered
with certify.attacks.kind); a `Threat` is one kind at one budget with its parameters, and asks its
kind for everything else (`threat.kind_info`, and the shortcuts below).

Observation threats (ball ε·σ_victim): random, mad, critic, sarsa, adversary, transfer (alias pgd,
the paper's PGD through the nominal DDPG). GNSS threats (physical): fixed, fixed-search,
varying-search, sequence-search, gradient-search, dynamic, spoofer. `clean` is no attack, `noise`
the receiver's noise alone. `certify attack --help` lists each kind's one-line doc.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .kind import RETIRED, ThreatContext, ThreatKind, kind_named, kinds, spellings

__all__ = ["Threat", "ThreatContext", "distinct", "entries_where", "entry_kind", "kind_named", "kinds", "load_learned"]


def _kind(name: str) -> ThreatKind:
    k = kind_named(name)
    if k is None and name in RETIRED:
        raise ValueError(f"{name!r} is no threat any more: {RETIRED[name]}")
    if k is None:
        raise ValueError(f"unknown threat {name!r}; choose from {', '.join(spellings())} (kind:budget)")
    return k


@dataclass(frozen=True)
class Threat:
    """One threat model: its kind (the name as spelled: `pgd` stays `pgd`), its budget (ε in the
    victim's σ units for an observation threat, the bias norm β for a GNSS one) and its named
    parameters (`rate`, `acc`, `flights`, `onset`: those its kind takes). `spec()` and `parse()`
    round-trip; results are keyed by the spec."""

    kind: str
    budget: float = 0.0
    params: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        k = _kind(self.kind)
        order = {p: i for i, p in enumerate(k.params)}
        unknown = [n for n, _ in self.params if n not in order]
        if unknown:
            raise ValueError(f"{self.kind} does not take {', '.join(unknown)}")
        object.__setattr__(self, "params", tuple(sorted(((n, float(v)) for n, v in self.params),
                                                        key=lambda p: order[p[0]])))  # fmt: skip

    @property
    def kind_info(self) -> ThreatKind:
        return _kind(self.kind)

    def param(self, name: str) -> float | None:
        return dict(self.params).get(name)

    # the searched kinds' caps, by their usual names
    rate = property(lambda self: self.param("rate"))
    accel = property(lambda self: self.param("acc"))
    flights = property(lambda self: None if self.param("flights") is None else int(self.param("flights")))

    def spec(self) -> str:
        if not self.kind_info.takes_budget:
            return self.kind
        return f"{self.kind}:{self.budget:g}{self.caps()}"

    def caps(self) -> str:
        """The parameters as a spec spells them after the budget (`:rate=1.2:acc=0.85`; '' for none)."""
        return "".join(f":{k}={v:g}" for k, v in self.params)

    @staticmethod
    def parse(text: str) -> Threat:
        name, sep, rest = text.strip().partition(":")
        k = _kind(name)
        if not k.takes_budget:
            if sep:
                raise ValueError(f"{name} takes no budget, got {text!r}")
            return Threat(name)
        head, *fields = rest.split(":")
        try:
            b = float(head)
        except ValueError:
            raise ValueError(f"{text!r} needs a numeric budget, e.g. {name}:1") from None
        if not (math.isfinite(b) and 0 <= b <= 100):
            raise ValueError(f"the budget in {text!r} must be in [0, 100]")
        got: dict[str, float] = {}
        for field in fields:
            pname, eq, value = field.partition("=")
            if pname not in k.params or not eq or pname in got:
                hint = (f"{name} takes {' and '.join(f'{c}=' for c in k.params)} after its budget, e.g. "
                        f"{name}:1:{k.params[0]}=2" if k.params else f"{name} takes only a budget")  # fmt: skip
                raise ValueError(f"{text!r}: {hint}")
            try:
                got[pname] = float(value)
            except ValueError:
                raise ValueError(f"{text!r}: {pname}= needs a number") from None
            if not (math.isfinite(got[pname]) and 0 <= got[pname] <= 1e6):
                raise ValueError(f"{text!r}: {pname}= must be a finite number >= 0")
            if pname in k.whole_params and not (got[pname] >= 1 and got[pname] == int(got[pname])):
                raise ValueError(f"{text!r}: {pname}= must be a whole number >= 1")
        th = Threat(name, b, tuple(got.items()))
        k.check(th)
        return th

    @staticmethod
    def suite_entry(entry: str, budget: float) -> Threat:
        """The threat a suite entry (`certify attack --threats`: a kind, or a kind with its
        parameters, `varying-search:rate=1.2:acc=0.85`) runs at `budget`."""
        name, sep, caps = entry.strip().partition(":")
        if not _kind(name).takes_budget:
            return Threat.parse(entry)
        return Threat.parse(f"{name}:{budget:g}" + (f":{caps}" if sep else ""))

    # --- what callers ask; the kind answers ----------------------------------------------------
    @property
    def is_clean(self) -> bool:
        return self.kind_info.clean

    @property
    def searched(self) -> bool:
        return self.kind_info.searched

    @property
    def learned(self) -> bool:
        return self.kind_info.learned

    @property
    def needs_nominal(self) -> bool:
        return self.kind_info.needs_nominal

    @property
    def attacker_model(self) -> str:
        return self.kind_info.attacker_model

    @property
    def needs_learned_model(self) -> bool:
        """A learned threat with something to learn (a spoofer of norm cap 0 is no attack)."""
        return self.kind_info.learned and self.kind_info.trains_at(self.budget)

    def counts_within(self, budget: float) -> bool:
        """Whether this threat lies within budget `budget` of its kind's units (the dynamic
        attack, which takes no budget, from its norm cap up)."""
        return self.kind_info.counts_within(self, budget)

    def vector_env(self, env_config, episodes: int, seed: int = 0, ctx: ThreatContext | None = None):
        """The batched env of `episodes` rows under this threat."""
        return self.kind_info.vector_env(self, env_config, episodes, seed, ctx or ThreatContext())

    def wrapper(self, ctx: ThreatContext | None = None, seed: int = 0):
        """env -> attacked env of a batched env, or None for no wrapper (clean; a searched threat,
        whose env is built per episode batch: vector_env)."""
        if self.searched:
            raise ValueError(f"{self.kind} has no fixed wrapper: its bias is searched per episode batch (vector_env)")
        return self.kind_info.wrapper(self, seed, ctx or ThreatContext())

    def metrics(self, env_config, episodes: int, seed: int = 0, ctx: ThreatContext | None = None):
        """envs.rollout.EpisodeMetrics of `episodes` episodes (seeds seed, seed + 1, ...)."""
        return self.kind_info.metrics(self, env_config, episodes, seed, ctx or ThreatContext())

    def single_env(self, env):
        """The single env under this threat (the monitor's closed loop), or ValueError."""
        out = self.kind_info.single_env(self, env)
        if out is None:
            raise ValueError(f"{self.spec()} has no single-env form; the monitor runs "
                             f"{', '.join(kinds_with_single_env())}")  # fmt: skip
        return out

    def verifier_threat(self, dt: float):
        """certify.reach.noise.VerifyThreat: an offset set containing every offset this threat
        applies (None where the verifier does not model the kind)."""
        return self.kind_info.verifier_threat(self, dt)


def kinds_with_single_env() -> tuple[str, ...]:
    """The attack kinds that have a single-env form (the monitor's closed loop runs those)."""
    return tuple(n for n in kinds(attack=True) if type(kind_named(n)).single_env is not ThreatKind.single_env)


def distinct(specs) -> list[str]:
    """The canonical specs of `specs` (strings or Threats), refusing one threat named twice in two
    spellings (fixed:1 and fixed:1.0, or pgd:1 and transfer:1, would run the same condition twice,
    and a table pooling them would count its episodes twice: an error bar √2 too small)."""
    seen: dict[str, str] = {}
    for s in specs:
        text = s.spec() if isinstance(s, Threat) else str(s)
        th = Threat.parse("clean" if text == "none" else text)  # a sweep's none is clean
        canon = Threat(th.kind_info.name, th.budget, th.params).spec()
        if canon in seen:
            raise ValueError(f"{seen[canon]!r} and {text!r} name the same threat ({canon}); give it once")
        seen[canon] = text
    return [Threat.parse("clean" if t == "none" else t).spec() for t in seen.values()]


def entry_kind(entry: str) -> ThreatKind:
    """The kind of a suite entry or spec (`critic`, `varying-search:rate=1.2`, `fixed:1`)."""
    return _kind(entry.strip().partition(":")[0])


def entries_where(entries, **where) -> list[str]:
    """The entries whose kind's attributes equal `where`: entries_where(threats, learned=True)."""
    return [e for e in entries if all(getattr(entry_kind(e), a) == v for a, v in where.items())]


def applicable_threats(bundle, threats: list[str]) -> tuple[list[str], dict[str, str]]:
    """(the threats that apply to this policy, {threat: why not} for the others): a threat that
    runs against the victim's own Q-function needs a critic, which an actor-only checkpoint (the
    fixed action's) does not have."""
    if "critic" in bundle.modules:
        return list(threats), {}
    no_q = set(entries_where(threats, needs_q=True))
    why = f"needs the policy's Q-function; a {bundle.meta.get('algorithm')} checkpoint has an actor only"
    return [t for t in threats if t not in no_q], {t: why for t in threats if t in no_q}


def command_threat(name: str, bias: float) -> Threat:
    """The threat of a `--attack(s)` entry of `certify rollout` / `certify evaluate`: `none` (clean,
    envs' word), a bare kind that takes a budget (`fixed`: at --bias), or any spec (`fixed:2`,
    `dynamic`, ...)."""
    if name == "none":
        return Threat("clean")
    if takes_bias(name):
        return Threat(name, bias)
    return Threat.parse(name)


def takes_bias(name: str) -> bool:
    """Whether a `--attack(s)` entry is a bare kind that takes its budget from --bias."""
    k = kind_named(name)
    return k is not None and k.takes_budget


def load_learned(kind: str, side, victim):
    """The cached model of a learned threat for this victim, from its sidecar (refused unless it
    was trained on the victim's weights and its bytes match their hash)."""
    return _kind(kind).load_learned(side, victim)
