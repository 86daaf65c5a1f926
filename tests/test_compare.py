"""`certify compare` on a tiny budget."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_compare_runs_and_writes_results(tmp_path):
    out = tmp_path / "cmp"
    results = tmp_path / "docs" / "RESULTS.md"
    r = subprocess.run([sys.executable, "-m", "certify", "compare", "--methods", "DDPG,CurAd", "--episodes", "3",
                        "--densities", "1,2", "--biases", "0.5,1.5", "--jobs", "2", "--out", str(out), "--results", str(results)],
                       capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "comparison.json").read_text())
    assert set(doc["summaries"]) == {"DDPG", "CurAd"}
    # 2 modes x (2 biases + dynamic) x 2 densities per method
    assert len(doc["summaries"]["DDPG"]) == 12
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert len(rows) == 2 * 12 * 3
    md = results.read_text()
    assert "The paper's claims" in md and ("Agrees" in md or "Does not reproduce" in md)
    for fig in (
        "reward_distributions.png",
        "mission_success.png",
        "dynamic_steps_divergence.png",
        "trajectories_3d.png",
    ):
        assert (out / "figures" / fig).read_bytes()[:4] == b"\x89PNG"
        assert fig in md


def test_compare_rejects_unknown_methods(tmp_path):
    r = subprocess.run([sys.executable, "-m", "certify", "compare", "--methods", "PPO", "--out", str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode == 2 and "unknown method" in r.stderr and r.stderr.count("\n") == 1
