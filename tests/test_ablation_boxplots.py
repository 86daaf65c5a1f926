"""examples/ablation_boxplots.py: the episodes it plots are the store's own, grouped by training
seed in block order, one task at a time; a task or method the store lacks is one clear line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))

from ablation_boxplots import describe, episodes_by_seed  # noqa: E402

from certify.runner.sweep import EvalJob  # noqa: E402
from certify.runner.sweep_store import METRICS, SweepStore  # noqa: E402


def _store(folder: Path) -> dict:
    """A store of two methods (A: seeds 0 and 3, two blocks each; B: one policy) on two tasks,
    every episode's return its own tag, so a mixed-up grouping shows."""
    jobs, want = [], {}
    for method in ("A#0", "A#3", "B"):
        for threat in ("fixed:0.05", "dynamic"):
            for block in (1, 0):  # written out of block order
                jobs.append(EvalJob(f"/p/{method}", method, threat, 8, 0, block, 4, False))
    store = SweepStore(folder, jobs)
    for j in jobs:
        tag = {"A#0": 100, "A#3": 200, "B": 300}[j.method] + (0 if j.threat == "fixed:0.05" else 50)
        rew = [-(tag + 10 * j.block + i) for i in range(4)]
        res = {m: [0.0] * 4 for m in METRICS} | {"reward": rew, "conflict_steps": [0.0, 2.0, 0.0, float(j.block)]}
        store.put(j, res, 0.1)
        want.setdefault((j.method, j.threat), {})[j.block] = rew
    store.close()
    return want


def test_the_episodes_are_the_stores_grouped_by_seed_in_block_order(tmp_path):
    want = _store(tmp_path / "s")
    got = episodes_by_seed(tmp_path / "s", "fixed:0.05", 8)
    assert sorted(got) == ["A", "B"] and sorted(got["A"]) == [0, 3] and list(got["B"]) == [0]
    for method, (base, seed) in {"A#0": ("A", 0), "A#3": ("A", 3), "B": ("B", 0)}.items():
        blocks = want[(method, "fixed:0.05")]
        np.testing.assert_array_equal(got[base][seed]["reward"], blocks[0] + blocks[1])
        np.testing.assert_array_equal(got[base][seed]["conflict_steps"], [0, 2, 0, 0, 0, 2, 0, 1])
    dyn = episodes_by_seed(tmp_path / "s", "dynamic", 8)
    assert dyn["A"][3]["reward"][0] == -250.0  # the other task's episodes, not these


def test_a_task_the_store_lacks_is_one_line(tmp_path):
    _store(tmp_path / "s")
    with pytest.raises(SystemExit, match="no finished job of threat 'fixed:1' at density 8"):
        episodes_by_seed(tmp_path / "s", "fixed:1", 8)
    with pytest.raises(SystemExit, match="not a certify sweep store"):
        episodes_by_seed(tmp_path / "nothing", "fixed:1", 8)
    (tmp_path / "s" / "manifest.json").write_text('{"keys": 3}')  # damaged: one line, no traceback
    with pytest.raises(SystemExit, match="is not a sweep manifest"):
        episodes_by_seed(tmp_path / "s", "fixed:0.05", 8)


def test_describe_gives_the_quartiles_and_matplotlibs_whiskers():
    x = np.array([1.0, 2, 3, 4, 5, 6, 7, 8, 100])
    d = describe(x)
    assert (d["q1"], d["median"], d["q3"]) == (3.0, 5.0, 7.0)
    assert d["whisker_lo"] == 1.0 and d["whisker_hi"] == 8.0  # 100 lies beyond q3 + 1.5 IQR = 13
    assert d["mean"] == pytest.approx(x.mean()) and d["n"] == 9


def test_the_command_writes_the_figures_and_their_numbers(tmp_path):
    _store(tmp_path / "s")
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "ablation_boxplots.py"), "--store", str(tmp_path / "s"),
                        "--out", str(tmp_path / "fig"), "--stopping", "A,B", "--steps", "B"],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr
    for name in ("stopping_rewards", "stopping_conflicts", "stopping_nonzero", "steps_rewards"):
        assert (tmp_path / "fig" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    doc = json.loads((tmp_path / "fig" / "ablation_boxplots.json").read_text())
    assert doc["methods"]["A"]["seeds"]["3"]["episodes_with_conflict"] == 3
    assert doc["methods"]["A"]["pooled"]["reward"]["n"] == 16
    bad = subprocess.run([sys.executable, str(ROOT / "examples" / "ablation_boxplots.py"), "--store", str(tmp_path / "s"),
                          "--out", str(tmp_path / "f2"), "--stopping", "A,C"], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert bad.returncode != 0 and "no episodes of C" in bad.stderr and "Traceback" not in bad.stderr
