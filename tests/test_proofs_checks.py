"""Property checks of the paper's statements: repaired forms hold, written forms have real
counterexamples, and every property is shown able to fail on a planted violation."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from proofs_checks import eq17, lemma1, lemma2, lemma3, lemma4, theorem1, theorem2
from proofs_checks.finite_mdp import ObservedPolicy, expected_return, state_values, td_distribution
from proofs_checks.ledger import checks, search
from proofs_checks.sides import Sides

ROOT = Path(__file__).resolve().parents[1]
FAST = settings(
    max_examples=200, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck)
)


@FAST
@given(lemma1.repaired_inputs())
def test_lemma1_repaired_kantorovich_rubinstein_holds(kw):
    assert lemma1.repaired(**kw).holds


@FAST
@given(lemma2.repaired_inputs())
def test_lemma2_repaired_lipschitz_holds(kw):
    assert lemma2.repaired(**kw).holds


@FAST
@given(lemma3.repaired_inputs())
def test_lemma3_repaired_pushforward_contracts(kw):
    assert lemma3.repaired(**kw).holds


@FAST
@given(lemma4.repaired_inputs())
def test_lemma4_repaired_triangle_bound_holds(kw):
    assert lemma4.repaired(**kw).holds


@FAST
@given(eq17.repaired_inputs())
def test_eq17_repaired_lipschitz_reward_holds(kw):
    assert eq17.repaired(**kw).holds


@FAST
@given(theorem1.stage_pairs())
def test_theorem1_repaired_residual_bound_holds(kw):
    assert theorem1.repaired(**kw).holds


@FAST
@given(theorem2.attack_inputs())
def test_theorem2_eq41_repaired_telescoping_holds(kw):
    assert theorem2.repaired_41(**kw).holds


@FAST
@given(theorem2.stage_inputs())
def test_theorem2_eq42_repaired_chained_telescoping_holds(kw):
    assert theorem2.repaired_42(**kw).holds


WRITTEN = [c for c in checks() if c.form == "as written"]


@pytest.mark.parametrize("check", WRITTEN, ids=[c.statement for c in WRITTEN])
def test_as_written_counterexample_is_real_and_survives_shrinking(check):
    r = search(check, 200)
    assert r["verdict"] == "counterexample found"
    again = check.fn(**r["example"])  # recompute from the shrunk example itself
    assert not again.holds and again.lhs > again.rhs
    assert r["lhs"] == pytest.approx(again.lhs) and r["rhs"] == pytest.approx(again.rhs)


REPAIRED = [c for c in checks() if c.form == "repaired"]


@pytest.mark.parametrize("check", REPAIRED, ids=[c.statement for c in REPAIRED])
def test_each_repaired_property_catches_a_planted_violation(check):
    """Halve the right side: a check that cannot fail would still report 'holds'."""

    def planted(**kw):
        s = check.fn(**kw)
        return Sides(s.lhs, 0.5 * s.rhs)

    assert search(replace(check, fn=planted), 200)["verdict"] == "counterexample found"


def test_finite_mdp_values_and_td_laws_are_exact():
    from proofs_checks.finite_mdp import FiniteMDP

    # one state, one action, reward 1, γ = 0.5: V = 2, every TD error of the exact critic is 0
    mdp = FiniteMDP(P=np.ones((1, 1, 1)), R=np.ones((1, 1)), gamma=0.5, mu0=np.ones(1), positions=np.zeros(1))
    pol = ObservedPolicy(pi=np.zeros(1, dtype=np.int64), omega=np.eye(1))
    assert state_values(mdp, pol)[0] == pytest.approx(2.0)
    v, w = td_distribution(mdp, pol, np.array([[2.0]]))
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    assert w.sum() == pytest.approx(1.0)
    assert expected_return(mdp, pol) == pytest.approx(2.0)


def test_known_minimal_counterexamples():
    assert not lemma3.as_written(np.array([0.0]), np.array([1.0]), lemma3.LipFn((), 0.0)).holds
    assert not lemma4.as_written(0.0, 1.0, np.array([5.0]), np.array([5.0])).holds
    assert not eq17.as_written(0.0, 1.0, eq17.LipFn((("abs", 1.0, 0.0),))).holds


@pytest.mark.slow
def test_certify_proofs_prints_the_ledger_and_json(tmp_path):
    r = subprocess.run([sys.executable, "-m", "certify", "proofs", "--max-examples", "50", "--json"],
                       capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert len(rows) == 16 and {x["form"] for x in rows} == {"as written", "repaired"}
    assert all(x["verdict"] == "holds on all examples" for x in rows if x["form"] == "repaired")
    text = subprocess.run([sys.executable, "-m", "certify", "proofs", "--max-examples", "50"], capture_output=True,
                          text=True, cwd=ROOT).stdout  # fmt: skip
    assert "Lemma 3 (eq. 31)" in text and "counterexample:" in text
