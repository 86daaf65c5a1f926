"""Slow suites (`make test-slow`, run by CI after the default suite): the default report end to
end on the shipped policy, and coverage simulations with more repetitions."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]


def test_the_default_report_on_the_shipped_policy(tmp_path):
    out = tmp_path / "report"
    r = subprocess.run([sys.executable, "-m", "certify", "report", "--quiet", "--out", str(out)], capture_output=True,
                       text=True, cwd=tmp_path, timeout=900)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rep = json.loads((out / "report.json").read_text())
    assert len(rep["certificates"]) == 9  # ten attacks, one of them (PGD-4, the last stage) is the reference
    for cert in rep["certificates"]:
        for key in ("telescoping", "telescoping_mean_form"):
            assert cert["bounds"][key]["verdict"] == "held"
    lips = rep["lipschitz"]["critic"]
    assert lips["lower"]["value"] <= lips["lipsdp"]["value"] <= lips["product"]["value"] * (1 + 1e-9)
    assert rep["local_bounds_auto_lirpa"]["actor_pre_tanh"]["contained"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_w1_bootstrap_coverage_with_many_repetitions():
    from certify.wasserstein import w1_bootstrap

    rng = np.random.default_rng(10)
    reps = 600
    hits = 0
    for r in range(reps):
        ci = w1_bootstrap(rng.normal(size=200), rng.normal(2.0, 1.0, size=200), resamples=400, seed=r)
        hits += ci.low <= 2.0 <= ci.high
    assert 0.91 <= hits / reps <= 0.98
