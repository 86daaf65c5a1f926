"""Multi-seed aggregate statistics against rliable's definitions (the reference implementation,
installed by `make install` without its plotting deps), and the bootstrap's coverage."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from certify.stats.multiseed import iqm, median, poi_ci, probability_of_improvement, stratified_bootstrap_ci

rl = pytest.importorskip("rliable.metrics", reason="rliable is not installed (make install adds it)")


def score_matrix(max_runs=7, max_tasks=4):
    return st.tuples(st.integers(1, max_runs), st.integers(1, max_tasks)).flatmap(
        lambda shape: arrays(np.float64, shape, elements=st.floats(-100, 100, allow_nan=False)))


@settings(max_examples=60, deadline=None)
@given(score_matrix())
def test_iqm_and_median_equal_rliables(s):
    assert iqm(s) == pytest.approx(float(rl.aggregate_iqm(s)), rel=1e-12, abs=1e-12)
    assert median(s) == pytest.approx(float(rl.aggregate_median(s)), rel=1e-12, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(score_matrix(), st.integers(1, 6), st.data())
def test_probability_of_improvement_equals_rliables(x, m, data):
    y = data.draw(arrays(np.float64, (m, x.shape[1]), elements=st.floats(-100, 100, allow_nan=False)))
    assert probability_of_improvement(x, y) == pytest.approx(float(rl.probability_of_improvement(x, y)), abs=1e-12)


def test_probability_of_improvement_is_one_half_against_itself_and_one_for_a_dominating_method():
    x = np.random.default_rng(0).normal(size=(5, 3))
    assert probability_of_improvement(x, x) == pytest.approx(0.5)
    assert probability_of_improvement(x + 100, x) == 1.0


def test_the_stratified_bootstrap_interval_covers_the_mean_near_its_nominal_rate():
    """Percentile bootstrap of the mean of 5 runs x 3 tasks of N(0, 1): coverage of 0 near 95%
    (the percentile interval under-covers at n = 5: 0.875 with these seeds, asserted >= 0.8)."""
    rng = np.random.default_rng(1)
    hits = 0
    trials = 200
    for t in range(trials):
        s = rng.normal(size=(5, 3))
        _, lo, hi = stratified_bootstrap_ci(s, lambda a: float(a.mean()), reps=300, seed=t)
        hits += lo <= 0.0 <= hi
    assert hits / trials >= 0.8


def test_the_intervals_contain_their_point_estimates_and_are_seeded():
    x = np.random.default_rng(2).normal(size=(5, 4))
    p, lo, hi = stratified_bootstrap_ci(x, reps=200, seed=3)
    assert lo <= p <= hi and (p, lo, hi) == stratified_bootstrap_ci(x, reps=200, seed=3)
    q, qlo, qhi = poi_ci(x + 0.5, x, reps=200, seed=3)
    assert qlo <= q <= qhi and q > 0.5


def test_a_seed_folder_expands_to_one_method_per_training_seed_and_aggregates_over_them(tmp_path):
    import shutil
    from pathlib import Path

    from certify.runner.seed_runs import across_seeds, expand_seed_folders, split_method

    root = Path(__file__).resolve().parents[1] / "policies"
    for s in (0, 1, 2):
        shutil.copytree(root / "ddpg", tmp_path / "multi" / f"seed_{s}")
    methods = expand_seed_folders({"DDPG": str(tmp_path / "multi"), "SA-MDP": str(root / "sa")})
    assert sorted(methods) == ["DDPG#0", "DDPG#1", "DDPG#2", "SA-MDP"]
    assert split_method("DDPG#2") == ("DDPG", 2) and split_method("SA-MDP") == ("SA-MDP", None)
    groups = {}
    rng = np.random.default_rng(0)
    for m in ("A", "B"):
        for s in range(5):
            for t in ("none", "fixed:1"):
                for n in (1, 4):
                    v = rng.normal() + (3.0 if m == "B" else 0.0)
                    groups[f"{m}#{s}|{t}|{n}"] = {"method": f"{m}#{s}", "threat": t, "density": n,
                                                  "reward": {"mean": v}, "success": {"mean": 1.0}}
    agg = across_seeds(groups, reference="A", reps=300)
    assert agg["reference"] == "A" and len(agg["tasks"]) == 4
    b = agg["methods"]["B"]
    assert b["seeds"] == [0, 1, 2, 3, 4] and b["iqm"][1] <= b["iqm"][0] <= b["iqm"][2]
    assert b["poi_over_reference"][0] > 0.9 and "poi_over_reference" not in agg["methods"]["A"]


def test_the_seeds_page_tabulates_every_method_with_its_intervals():
    from argparse import Namespace

    from certify.runner.seed_runs import across_seeds, seeds_markdown

    rng = np.random.default_rng(1)
    groups = {}
    for m in ("A", "B"):
        for s in range(3):
            for t in ("none", "fixed:1"):
                groups[f"{m}#{s}|{t}|1"] = {"method": f"{m}#{s}", "threat": t, "density": 1,
                                            "reward": {"mean": float(rng.normal())}, "success": {"mean": 0.5},
                                            "conflict_steps": {"mean": 1.0}}
    agg = across_seeds(groups, reference="A", reps=100)
    md = seeds_markdown(agg, groups, {f"{m}#{s}": "/nonexistent" for m in "AB" for s in range(3)},
                        Namespace(argv=["sweep", "--x"]))  # fmt: skip
    assert md.startswith("# Results over training seeds") and "`certify sweep --x`" in md
    assert "| A | 3 |" in md and "| B | 3 |" in md and "(reference)" in md
    assert "| B | 50% (50-50) | 1.00 (1.00-1.00) | 50% (50-50) | 1.00 (1.00-1.00) |" in md


def test_a_seeds_action_verdict_comes_from_its_summary_or_its_curriculum_stage_log(tmp_path):
    import json

    from certify.runner.seed_runs import _seed_diagnostics

    run, stage, bare = tmp_path / "run", tmp_path / "stage", tmp_path / "bare"
    for d in (run, stage, bare):
        d.mkdir()
    (run / "train_summary.json").write_text(json.dumps({"action_diagnostics": {"verdict": "constant"}}))
    (stage / "policy.json").write_text(json.dumps({"stage_log": [{"stage": 4, "policy": {"verdict": "constant"}},
                                                                 {"stage": 5, "policy": {"verdict": "varies"}}]}))  # fmt: skip
    (bare / "policy.json").write_text(json.dumps({"algorithm": "ddpg"}))
    got = _seed_diagnostics({"A#0": str(run), "A#1": str(stage), "A#2": str(bare)})
    assert got == {"A": ["constant", "varies (stage 5)", "not recorded"]}
