"""Every bench and example script still loads: its imports from this project resolve (a script
whose import broke when a function moved, as bench/verify_overestimation.py's `reduce_order` did,
turns this red). Loaded as a module, not as __main__, so nothing runs."""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p.relative_to(ROOT).as_posix() for d in ("bench", "examples") for p in (ROOT / d).glob("*.py"))


def test_the_scripts_are_found():
    assert len(SCRIPTS) >= 20 and "bench/verify_overestimation.py" in SCRIPTS


@pytest.mark.parametrize("script", SCRIPTS)
def test_each_script_loads_with_its_imports(script):
    names = runpy.run_path(str(ROOT / script), run_name="script_under_test")
    assert callable(names.get("main")), "a script runs through its main()"
