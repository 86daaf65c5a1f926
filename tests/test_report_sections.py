"""The report as a list of sections (certify/report/section.py, certify/report/parts/): the δ split
is the sum of the sections' declared statements, a section that makes another number stops the
report, a new section is one file that the pipeline and the document then take, and the
certificate section counts a statistical term nobody named as a statement of its own."""

from __future__ import annotations

import sys
import textwrap
from types import SimpleNamespace

import pytest

from certify.attacks.threats import Threat
from certify.report import section as S
from certify.report.config import ReportConfig


def _plan(n_conditions: int = 4, smoothing=None, members: int = 3) -> S.Plan:
    cfg = ReportConfig(policy=None, attacker=None, attacks=[], episodes=4, out=None, threats=("random",))
    conds = tuple([Threat("pgd", 4.0)] + [Threat("fixed", float(i + 1)) for i in range(n_conditions - 1)])
    return S.Plan(cfg, conds, conds[0], {"gnss": [0.5, 1.0], "obs": [1.0]} if smoothing is None else smoothing, members)


def test_the_delta_split_is_the_sum_of_the_sections_statements():
    for n, smoothing in ((1, {}), (4, None), (9, {"gnss": [0.25]})):
        plan = _plan(n, smoothing)
        rows = sum(len(v) for v in plan.smoothing.values())
        assert S.statement_total(S.sections(), plan) == 1 + 3 * (n - 1) + rows


def test_the_bar_counts_every_sections_tasks():
    plan = _plan(4)
    # episodes (2 per condition + the clean population), the suite, Lipschitz x2, auto_LiRPA, Rad_K's
    # members, forgetting, a certificate per attacked condition, a smoothing row each
    assert S.task_total(S.sections(), plan) == 2 * 4 + 1 + 1 + 2 + 1 + 3 + 1 + 3 + 3


NEW_SECTION = '''
"""A test section: two statistical statements, one line in the document."""

from certify.report.section import Section, register


@register
class TwoStatements(Section):
    name = "two_statements"
    order = 35
    render_order = 45

    def statements(self, plan):
        return 2

    def statement_note(self, plan):
        return "two for the test section"

    def compute(self, run, got):
        return {"made": 2}

    def made(self, value):
        return value["made"]

    def render(self, d, r):
        d.para("the test section renders " + str(r["two_statements"]["made"]))
'''


@pytest.fixture
def one_more_section(tmp_path, monkeypatch):
    from certify.report import parts as package

    (tmp_path / "two_statements.py").write_text(textwrap.dedent(NEW_SECTION))
    S.sections()  # loaded before the path grows and the copy: what is restored afterwards is the full registry
    monkeypatch.setattr(package, "__path__", [*package.__path__, str(tmp_path)])
    monkeypatch.setattr(S, "_REGISTRY", dict(S._REGISTRY))
    monkeypatch.setattr(S, "_LOADED", False)
    yield
    sys.modules.pop("certify.report.parts.two_statements", None)


def test_a_new_section_is_one_file_and_its_statements_join_the_split(one_more_section):
    from certify.report.parts.union_bound import UnionBound

    plan = _plan(4)
    secs = S.sections()
    assert "two_statements" in [s.name for s in secs]
    assert S.statement_total(secs, plan) == 1 + 3 * 3 + 3 + 2
    run = SimpleNamespace(plan=plan, sections=secs, cfg=plan.cfg)
    text = UnionBound().compute(run, {})
    assert "split over the report's 15 statistical statements" in text and "two for the test section" in text
    S.check_made(secs, plan, {"two_statements": {"made": 2}, "certificates": _certs(3), "rademacher": _rad(),
                              "smoothing": [{}] * 3})  # fmt: skip
    with pytest.raises(RuntimeError, match="two_statements"):
        S.check_made(secs, plan, {"two_statements": {"made": 1}, "certificates": _certs(3), "rademacher": _rad(),
                                  "smoothing": [{}] * 3})  # fmt: skip
    two = next(s for s in secs if s.name == "two_statements")
    from certify.report.doc import Doc

    d = Doc()
    two.render(d, {"two_statements": {"made": 2}})
    assert "the test section renders 2" in d.to_markdown()
    assert two.render_order is not None


def _term(tid: str, kind: str = "statistical") -> dict:
    return {"id": tid, "kind": kind}


def _certs(n: int, extra=()):
    terms = [_term("return_lower_bound"), _term("gap_upper_bound"), _term("telescoping_population"),
             _term("concentration_sound"), _term("rad_K"), _term("delta_A_upper", "asymptotic"), *extra]  # fmt: skip
    return [SimpleNamespace(terms=terms) for _ in range(n)]


def _rad():
    return {"rademacher": {"upper_bound": 1.0}}


def test_a_statistical_term_nobody_counted_stops_the_report():
    from certify.report.parts.certificates import Certificates

    c = Certificates()
    assert c.made(_certs(2)) == 6 == c.statements(_plan(3))
    assert c.made(_certs(2, extra=[_term("a_new_bound")])) == 8  # its own statement: the check then fails
    plan = _plan(3, smoothing={})
    with pytest.raises(RuntimeError, match="certificates"):
        S.check_made(S.sections(), plan, {"certificates": _certs(2, extra=[_term("a_new_bound")]), "rademacher": _rad(),
                                          "smoothing": []})  # fmt: skip
    assert {t["id"] for t in c.statistical_terms(_certs(1))} == {"return_lower_bound", "gap_upper_bound",
                                                                 "telescoping_population", "concentration_sound", "rad_K"}


def test_every_section_has_a_name_of_its_own_and_one_renders_each_heading():
    secs = S.sections()
    assert len({s.name for s in secs}) == len(secs)
    rendered = [s.render_order for s in secs if s.render_order is not None]
    assert len(set(rendered)) == len(rendered)
