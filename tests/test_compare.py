"""`certify compare` on a tiny budget."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from certify.attacks.threats import Threat

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_compare_runs_and_writes_results(tmp_path):
    out = tmp_path / "cmp"
    results = tmp_path / "docs" / "RESULTS.md"
    r = subprocess.run([sys.executable, "-m", "certify", "compare", "--methods", "DDPG,CurAd", "--episodes", "3",
                        "--densities", "1,2", "--biases", "0.5,1.5", "--jobs", "2", "--out", str(out), "--results", str(results),
                        "--threats", "random,mad,fixed", "--budgets", "0.5,1", "--attack-density", "2"],
                       capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "comparison.json").read_text())
    assert set(doc["summaries"]) == {"DDPG", "CurAd"}
    # 2 modes x (2 biases + dynamic) x 2 densities per method
    assert len(doc["summaries"]["DDPG"]) == 12
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert len(rows) == 2 * 12 * 3
    md = results.read_text()
    suite = doc["attack_suite"]
    assert suite["threats"] == ["random", "mad", "fixed"] and suite["density"] == 2
    for name, res in suite["methods"].items():
        seen = []
        for b in ("0.5", "1"):
            entry = res["budgets"][b]
            assert [t["spec"] for t in entry["threats"]] == [f"random:{b}", f"mad:{b}", f"fixed:{b}"]
            seen += entry["threats"]
            assert entry["strongest_selection_return_mean"] == min(t["return_mean"] for t in seen)
            model = Threat.parse(entry["strongest"]).attacker_model
            assert (f"**{entry['strongest_selection_return_mean']:.2f}** ({entry['strongest']}, {model}) | "
                    f"{entry['strongest_return_mean']:.2f} |") in md, name  # the fresh seeds' mean beside it
    assert "Most robust at budget 1 under its own strongest attack" in md
    assert md.index("fixed (faithful)") < md.index("fixed (obs-only)")  # the faithful mode leads
    diags = doc["action_diagnostics"]
    assert set(diags) == {"DDPG", "CurAd"} and diags["DDPG"]["verdict"] == "varies"
    assert "Does each method use its observation?" in md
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


def test_compare_rejects_unknown_threats_before_any_work(tmp_path):
    r = subprocess.run([sys.executable, "-m", "certify", "compare", "--methods", "DDPG", "--threats", "mad,laser",
                        "--out", str(tmp_path / "c")], capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode == 2 and "unknown threat" in r.stderr and r.stderr.count("\n") == 1
    assert not (tmp_path / "c").exists()


def test_a_constant_or_weak_method_is_ranked_apart():
    from certify.report.comparison import ranked_apart

    ddpg = {"verdict": "varies", "clean_return": -40.0}
    assert ranked_apart(ddpg, ddpg) is None
    assert "constant" in ranked_apart({"verdict": "constant", "clean_return": -40.0}, ddpg)
    assert "15%" in ranked_apart({"verdict": "varies", "clean_return": -46.5}, ddpg)
    assert ranked_apart({"verdict": "varies", "clean_return": -45.9}, ddpg) is None


def test_the_suite_table_names_each_threats_attacker_model():
    from certify.runner.compare_suite import suite_markdown

    row = {"spec": "fixed-search:1", "kind": "fixed-search", "return_mean": -150.0, "success": 0.1, "conflict_steps": 4.0}
    mpc = {**row, "spec": "mpc:1", "kind": "mpc", "return_mean": -500.0}
    suites = {"DDPG": {"clean": {"return_mean": -49.0},
                       "budgets": {"1": {"threats": [row, mpc], "strongest": "mpc:1", "strongest_return_mean": -490.0}}}}
    text = "\n".join(suite_markdown(suites, ["fixed-search", "mpc"], [1.0], 4, 10))
    assert "| fixed-search (oracle) | mpc (causal) |" in text and "(mpc:1, causal)" in text
