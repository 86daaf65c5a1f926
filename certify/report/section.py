"""A report section: one object per part of `certify report` that a user names (the outcomes, the
attack suite, the Lipschitz brackets, the certificates, the smoothing rows, ...).

Each section declares, before anything runs, how many statistical statements it makes (its shares
of the report-wide δ) and how many progress-bar tasks it runs, from the report's `Plan`; it
computes from the results of the sections before it, names the report.json entries it writes,
the statistical terms it made (each labelled with its share of δ) and how many statements it did
make, and renders itself into the document. The pipeline is the list of sections (every module
of certify.report.parts, registered with `@register`, in `order`): the δ split is the sum of
their declared statements, correct by construction, and a run whose sections made another
number of statements than they declared stops with an error rather than print a confidence that
is wrong. A new section is one new module there plus its test.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar


@dataclass(frozen=True)
class Plan:
    """What a report computes, known before its statistics run: the sections' counts come from it.
    conditions: the certified conditions, the reference first (the attack suite's strongest
    included); smoothing: threat -> budgets of the smoothing rows; members: the policies Rad_K's
    class flies besides the policy."""

    cfg: Any
    conditions: tuple
    reference: Any
    smoothing: dict
    members: int

    @property
    def certificates(self) -> int:
        return len(self.conditions) - 1

    @property
    def smoothing_rows(self) -> int:
        return sum(len(v) for v in self.smoothing.values())


class Section:
    """The base of every section; a subclass sets `name` and `order` and overrides what it does."""

    name: ClassVar[str]  # its results' key (and its report.json entry unless `fields` says otherwise)
    order: ClassVar[float]  # compute order (reads only the results of sections of lower order)
    render_order: ClassVar[float | None] = None  # its place in report.md / report.html (None: renders nothing)
    before_plan: ClassVar[bool] = False  # runs before the plan is made, and may add conditions to it

    def statements(self, plan: Plan) -> int:
        """The statistical statements it makes (each at δ/m, m the report's total)."""
        return 0

    def statement_note(self, plan: Plan) -> str | None:
        """How its statements are counted, for the union-bound sentence (None: it makes none)."""
        return None

    def tasks(self, plan: Plan) -> int:
        """Progress-bar updates it makes."""
        return 0

    def compute(self, run, got: dict) -> Any:
        """Its result, from the run (certify.report.stages.Run) and the results so far (`got`)."""
        return None

    def more_conditions(self, value) -> list:
        """Conditions a before_plan section adds to the certified ones."""
        return []

    def fields(self, value) -> dict:
        """Its report.json entries."""
        return {self.name: value}

    def statistical_terms(self, value) -> list:
        """The statistical terms it made (Term objects or their dicts), to be labelled with their share."""
        return []

    def made(self, value) -> int:
        """The statistical statements it actually made (checked against `statements`)."""
        return 0

    def render(self, d, r: dict) -> None:
        """Its part of the document `d` (certify.report.doc.Doc) from the written report `r`."""


_REGISTRY: dict[str, Section] = {}
_LOADED = False


def register(cls: type[Section]) -> type[Section]:
    if cls.name in _REGISTRY and type(_REGISTRY[cls.name]) is not cls:
        raise RuntimeError(f"two report sections are named {cls.name!r}")
    _REGISTRY[cls.name] = cls()
    return cls


def sections() -> list[Section]:
    """Every registered section, in compute order."""
    global _LOADED
    if not _LOADED:
        from certify.report import parts as package
        from common.package_modules import import_all

        import_all(package)
        _LOADED = True
    return sorted(_REGISTRY.values(), key=lambda s: (s.order, s.name))


def statement_total(secs: list[Section], plan: Plan) -> int:
    """m: the report's statistical statements, the sum of its sections' (each statement at δ/m)."""
    return sum(s.statements(plan) for s in secs)


def task_total(secs: list[Section], plan: Plan) -> int:
    return sum(s.tasks(plan) for s in secs)


def check_made(secs: list[Section], plan: Plan, got: dict) -> None:
    """Refuse a report whose sections made another number of statistical statements than they
    declared before running (their δ shares were computed from the declared ones: a confidence
    stated with the wrong share would be wrong)."""
    made = {s.name: s.made(got.get(s.name)) for s in secs}
    declared = {s.name: s.statements(plan) for s in secs}
    wrong = {k: (declared[k], made[k]) for k in made if made[k] != declared[k]}
    if wrong:
        raise RuntimeError("report sections made other statistical statements than they declared (declared, made): "
                           f"{wrong}")
