"""Slow suites (`make test-slow`, run by CI after the default suite): the default report end to
end on the shipped policy, and coverage simulations with more repetitions."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]


def test_the_default_report_on_the_shipped_policy(tmp_path):
    out = tmp_path / "report"
    r = subprocess.run([sys.executable, "-m", "certify", "report", "--quiet", "--out", str(out)], capture_output=True,
                       text=True, cwd=tmp_path, timeout=2400)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rep = json.loads((out / "report.json").read_text())
    from certify.report.config import DEFAULT_ATTACKS
    from certify.report.suite import condition_of

    # ten attacks, one of them (PGD-4, the last stage) the reference, plus the suite's strongest
    # threat within each budget where it is not one of them (the searched constant bias, say)
    strongest = {condition_of(e["strongest"]).spec() for e in rep["attack_suite"]["budgets"].values() if e["strongest"]}
    assert len(rep["certificates"]) == 9 + len(strongest - set(DEFAULT_ATTACKS.split(",")))
    assert {c["attack"] for c in rep["certificates"]} >= strongest
    for cert in rep["certificates"]:
        for key in ("telescoping", "telescoping_mean_form"):
            assert cert["bounds"][key]["verdict"] == "held"
    lips = rep["lipschitz"]["critic"]
    assert lips["lower"]["value"] <= lips["lipsdp"]["value"] <= lips["product"]["value"] * (1 + 1e-9)
    assert rep["local_bounds_auto_lirpa"]["actor_pre_tanh"]["contained"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]
    # the smoothing certificate is never above what an attack in the suite leaves the smoothed policy
    assert {row["threat"] for row in rep["smoothing"]} == {"gnss", "obs"}
    for row in rep["smoothing"]:
        cert = next(t["value"] for t in row["terms"] if t["id"] == "smoothed_return_lower_bound")
        assert cert <= row["smoothed_clean_return"]
        for att in row["attacks"]:
            assert cert <= att["smoothed"]["mean_return"] + 3 * att["smoothed"]["sem"]
    for cert in rep["certificates"]:
        t = {x["id"]: x["value"] for x in cert["terms"]}
        assert t["return_lower_bound"] <= cert["population"]["mean_a"]
        assert t["gap_upper_bound"] >= abs(cert["population"]["mean_a"] - cert["population"]["mean_k"])
        assert t["delta_A_upper"] >= 0


