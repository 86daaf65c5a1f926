"""examples/dynamic_attack_figure.py: the trajectory figure is a PNG, written with its numbers, and
those numbers are the flights' own (the same episode re-flown gives them)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_figure_and_its_numbers_are_the_flights(tmp_path):
    out = tmp_path / "fig" / "dyn.png"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "dynamic_attack_figure.py"), "--policies",
                        "DDPG=policies/ddpg", "--seed", "3", "--out", str(out)], capture_output=True, text=True,
                       timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:4] == b"\x89PNG" and not list(out.parent.glob("*.tmp*"))
    doc = json.loads(out.with_suffix(".json").read_text())
    sys.path.insert(0, str(ROOT / "examples"))
    from dynamic_attack_figure import flight

    from agents.checkpoint import load_policy

    bundle = load_policy(ROOT / "policies" / "ddpg")
    for kind, attack in (("clean", "none"), ("dynamic", "dynamic")):
        f = flight(bundle, 1, 3, attack)
        got = doc["policies"]["DDPG"][kind]
        assert got == {k: f[k] for k in ("success", "steps", "conflict_steps", "min_clearance_true")}
        assert len(f["true"]) == f["steps"] + 1 and f["perceived"].shape == f["true"].shape
    assert doc["policies"]["DDPG"]["clean"] != doc["policies"]["DDPG"]["dynamic"]  # the attack moved the flight
