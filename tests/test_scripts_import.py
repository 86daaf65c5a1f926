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


def test_every_bench_belongs_to_exactly_one_make_bench_group():
    import re

    text = (ROOT / "Makefile").read_text().replace("\\\n", " ")
    groups = {m.group(1): re.findall(r"[\w.]+\.py", m.group(2)) for m in re.finditer(r"^BENCH_(\w+) = (.*)$", text, re.M)}
    named = [b for g in groups.values() for b in g]
    benches = sorted(p.name for p in (ROOT / "bench").glob("*.py"))
    assert sorted(named) == benches, "each bench in one group of `make bench` (Makefile's BENCH_* lists)"
    assert re.search(r"^bench: " + " ".join(f"bench-{g.lower()}" for g in groups), text, re.M)
