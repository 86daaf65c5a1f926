"""The verifier's set domain: what a representation of sets does for the closed-loop step, so that
the step's code (certify.reach.verifier, certify.reach.tree) never asks which representation runs.

A value of a representation (certify.reach.interval.Interval, certify.reach.affine.Aff) answers
the set-value protocol: arithmetic, the elementary functions, `interval()`, `lift(box)`,
`widened(by)`, `intersect`, `angle_near`, `with_rows`, rows by indexing. A `Domain` adds what only
the representation as a whole can decide (the strategy, as CORA's and LazySets' set classes):

    start(sc, lo, hi)           the start set (B, 3) lifted: (position, bias state or None)
    actor(bounds, p, c, v, s)   the actor's action over perceived sets p (CROWN, s³ sub-boxes)
    joined(f, p, prev, m, mp)   the step bounded on m³ pieces of p and joined (None: no join)
    tighter(a, b)               elementwise the tighter of two enclosures of one value
    remainder(step)             the step with its own error moved where later steps can cancel it
    reduce(values)              values that share symbols, reduced together (order reduction)
    gathered(parts, B, nv)      B rows of nv values from batches' results

and, for the set-splitting verifier (certify.reach.tree), a row's state apart from its batch:

    row_state(values, i), pack(states), split(state), start_box(sc, state)

Every method must over-approximate: a value contains every point the exact computation reaches
from the points of its inputs. A new representation is one module in certify/reach/domains/
that defines its Domain and calls `register` (tests/test_reach_domains.py adds one and runs it).
`reach`, `verify` and `verify_tree` take `domain=` (a Domain or its name; None: "affine").
"""

from __future__ import annotations

DEFAULT = "affine"


class Domain:
    """A set representation's strategy for the verifier's step (the module docstring lists the
    methods). The defaults are the trivial versions: no pieced join, no remainder to move, no
    reduction."""

    name: str = ""
    summary: str = ""

    def start(self, sc, lo, hi):
        raise NotImplementedError

    def actor(self, bounds, perceived, centre, vel, splits: int):
        raise NotImplementedError

    def joined(self, on_pieces, perceived, prev, pieces: int, prev_pieces: int):
        return None

    def tighter(self, a, b):
        raise NotImplementedError

    def remainder(self, step):
        return step

    def reduce(self, values: list) -> list:
        return values

    def gathered(self, parts: list, B: int, nv: int) -> list:
        raise NotImplementedError

    def row_state(self, values: tuple, i: int) -> tuple:
        raise NotImplementedError

    def pack(self, states: list[tuple]) -> tuple:
        raise NotImplementedError

    def split(self, state: tuple) -> tuple[tuple, tuple]:
        raise NotImplementedError

    def start_box(self, sc, state: tuple):
        raise NotImplementedError


_REGISTRY: dict[str, Domain] = {}
_LOADED = False


def register(domain: Domain) -> Domain:
    """Add a domain under its name (a second one of the same name is refused)."""
    if not domain.name or domain.name in _REGISTRY:
        raise ValueError(f"a set domain needs a new name, got {domain.name!r}")
    _REGISTRY[domain.name] = domain
    return domain


def _load() -> None:
    global _LOADED
    if not _LOADED:
        from certify.reach import domains as package
        from common.package_modules import import_all

        import_all(package)
        _LOADED = True


def names() -> tuple[str, ...]:
    """The registered domains' names, the default first."""
    _load()
    return tuple(sorted(_REGISTRY, key=lambda n: (n != DEFAULT, n)))


def as_domain(domain: Domain | str | None) -> Domain:
    """A Domain from a Domain, a registered name or None (the default)."""
    if isinstance(domain, Domain):
        return domain
    _load()
    name = DEFAULT if domain is None else domain
    if name not in _REGISTRY:
        raise ValueError(f"unknown set domain {name!r} (known: {', '.join(names())})")
    return _REGISTRY[name]
