"""examples/verify_table.py: the coverage table reads a verify.json's per-pattern records."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("verify_table", ROOT / "examples" / "verify_table.py")
verify_table = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(verify_table)


def _doc() -> dict:
    enc = {"sampled_closest_approach_step": {"min": 29, "median": 29.5, "max": 30},
           "sampled_episode_steps": {"min": 91, "median": 92.0, "max": 94},
           "covers": "the approach only: certified to step 12, the attacks' closest approaches at steps 29-30"}
    return {"density": 2, "patterns": {"0": {"pattern": 0, "obstacles": [0, 1], "certified_steps": 12, "encounter": enc,
                                             "worst_clearance_found": 0.4371, "verify_s": 50.2, "search_s": 4.9,
                                             "verdict": "unknown after step 12 (encounter not covered)",
                                             "reasons": ["step 13: a zero horizontal displacement"],
                                             "clean": {"starts": 27, "reach_an_obstacle": 3, "min_clearance": -0.1}}}}


def test_a_row_names_the_scene_its_steps_and_what_it_covers():
    (row,) = verify_table.rows("DDPG", _doc())
    assert row == ["DDPG", "2", "0 (0,1)", "unknown after step 12", "12", "29-30", "91-94", "0.437", "3 of 27",
                   "a zero horizontal displacement", "the approach only", "55"]  # fmt: skip


def test_an_unreadable_result_is_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "verify.json"
    bad.write_text(json.dumps({"density": 1}))
    assert verify_table.main([f"X={bad}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a readable certify verify result" in err
