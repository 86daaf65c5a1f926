"""`make mutation`: mutation testing of the soundness-critical modules with cosmic-ray.

Each module is mutated against its own fast tests (the pins and the focused tests named below),
in a private copy of the checkout (the working tree is never mutated), two modules at a time.
Prints, per module and in all, `mutation score: K killed of N` (N: the mutants that ran, less
those documented as equivalent in mutation/equivalent.json), lists every surviving mutant, and
writes mutation/last_run.json.

    python mutation/run.py [--modules certify/stats/bounded_means.py,...] [--jobs 2] [--count-only]
                           [--sample N [--sample-seed S]]

--sample N runs a seeded uniform sample of N mutants per module (the others are marked skipped
before cosmic-ray runs): each module's score is then an estimate, printed with its exact
(Clopper-Pearson) 95% interval, a screen for where the pins are weak, not the full score.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the interpreter running this script (a bare `python` on PATH may be another one, without the
# project's packages: every mutant would then be "killed" by an ImportError)
PYTEST = f"{sys.executable} -m pytest -x -q -m 'not slow' -p no:cacheprovider -p no:xdist -p no:hypothesispytest"
# module -> the tests that pin it (fast ones first: each mutant runs them with -x, the slow-marked
# ones left out); every module a certificate or a verdict rests on
PIN_REACH = "tests/test_pin_reach_rules.py"
MODULES = {
    "certify/stats/bounded_means.py": ["tests/test_pin_statistics.py"],
    "certify/stats/episode_bootstrap.py": ["tests/test_pin_statistics.py"],
    "certify/stats/wasserstein.py": ["tests/test_pin_statistics.py"],
    "certify/stats/return_support.py": ["tests/test_pin_return_support.py"],
    "certify/stats/multiseed.py": ["tests/test_pin_union_bounds.py", "tests/test_multiseed.py", "tests/test_pin_foreign_and_scores.py"],
    "certify/stats/rademacher.py": ["tests/test_certify_math.py"],
    "certify/stats/w1_stream.py": ["tests/test_monitor.py", "tests/test_statistics.py"],
    "certify/smoothing/bounds.py": ["tests/test_pin_smoothing.py"],
    "certify/smoothing/certificate.py": ["tests/test_pin_union_bounds.py", "tests/test_pin_smoothing.py",
                                         "tests/test_smoothing_truncation.py"],
    "certify/smoothing/truncation.py": ["tests/test_smoothing_truncation.py"],
    "certify/attacks/smoothed_sequence.py": ["tests/test_smoothed_gnss_attacks.py"],
    "certify/bounds/certificate.py": ["tests/test_pin_union_bounds.py", "tests/test_certify_math.py", "tests/test_population_bounds.py"],
    "certify/bounds/telescoping.py": ["tests/test_certify_math.py"],
    "certify/bounds/lipschitz.py": ["tests/test_certify_math.py", "tests/test_numeric_soundness.py"],
    "certify/bounds/forgetting.py": ["tests/test_certify_math.py"],
    "certify/reach/interval.py": ["tests/test_pin_interval.py", "tests/test_reach_axis.py"],
    "certify/reach/affine.py": ["tests/test_pin_affine.py", "tests/test_affine_columns.py", "tests/test_reach_arithmetic.py",
                                "tests/test_reach_axis.py"],
    "certify/reach/symbols.py": ["tests/test_pin_affine.py", "tests/test_reach_arithmetic.py"],
    "certify/reach/affine_functions.py": ["tests/test_pin_affine.py", "tests/test_reach_arithmetic.py",
                                          "tests/test_affine_columns.py"],
    "certify/reach/symbol_columns.py": ["tests/test_affine_columns.py", "tests/test_reach_arithmetic.py"],
    "certify/reach/step_interval.py": ["tests/test_reach_arithmetic.py", "tests/test_reach_limit_edges.py", "tests/test_reach_pieces.py",
                                       "tests/test_affine_columns.py"],
    "certify/reach/flow_sets.py": [f"{PIN_REACH}::test_the_speed_clip_holds_the_envs_field_where_the_cap_straddles_the_box", "tests/test_reach_field_extremes.py",
                                   "tests/test_reach_axis.py", "tests/test_reach_obstacles.py", "tests/test_reach_arithmetic.py",
                                   "tests/test_planner_margin.py", "tests/test_planner_goal_floor.py"],
    "certify/reach/step_torch.py": ["tests/test_reach.py", "tests/test_planner_margin.py", "tests/test_planner_goal_floor.py"],
    "certify/reach/regimes.py": ["tests/test_reach_regimes.py"],
    "certify/reach/pieces.py": ["tests/test_reach_pieces.py"],
    "certify/reach/encounter.py": [PIN_REACH, "tests/test_reach_encounter.py"],
    "certify/reach/verifier.py": [PIN_REACH, "tests/test_reach_decisions.py", "tests/test_reach.py", "tests/test_reach_encounter.py",
                                  "tests/test_verify_wander.py"],
    "certify/reach/tree.py": [PIN_REACH, "tests/test_reach_decisions.py", "tests/test_reach_threat.py", "tests/test_reach.py"],
    "certify/reach/actor_bounds.py": [PIN_REACH, "tests/test_reach_arithmetic.py"],
    "certify/reach/noise.py": ["tests/test_verify_noise_onset.py", "tests/test_verify_wander.py"],
    "certify/reach/observed.py": ["tests/test_reach_obstacles.py"],
    "certify/reach/domain.py": ["tests/test_reach_domains.py"],
    "certify/reach/domains/boxes.py": ["tests/test_reach_domains.py", "tests/test_reach_obstacles.py"],
    "certify/reach/domains/affine_forms.py": ["tests/test_reach_domains.py", "tests/test_reach.py",
                                              "tests/test_reach_threat.py"],
    "certify/reach/threat.py": ["tests/test_verify_wander.py", "tests/test_reach_threat.py", "tests/test_verify_noise_onset.py"],
    "certify/reach/scenario.py": ["tests/test_verify_wander.py", "tests/test_planner_margin.py", "tests/test_reach_threat.py"],
    "certify/reach/search.py": ["tests/test_reach.py", "tests/test_verify_wander.py"],
    "certify/reach/order_reduction.py": ["tests/test_reach_arithmetic.py", "tests/test_reach_pieces.py"],
    "certify/monitor/runtime.py": ["tests/test_monitor.py", "tests/test_monitor_fallback.py", "tests/test_hostile_options.py"],
    "certify/monitor/evaluation.py": ["tests/test_monitor.py", "tests/test_pin_monitor_detection.py"],
    "certify/monitor/calibration.py": ["tests/test_monitor_calibration.py"],
    "certify/monitor/closed_loop.py": ["tests/test_monitor_fallback.py", "tests/test_monitor.py"],
    "certify/monitor/figures.py": ["tests/test_monitor.py"],
    "certify/foreign/monitor.py": ["tests/test_foreign_cli.py"],
    "certify/foreign/sb3_zip.py": ["tests/test_hostile_foreign.py", "tests/test_sb3_zip.py", "tests/test_pin_foreign_and_scores.py"],
    "certify/foreign/zip_members.py": ["tests/test_hostile_foreign.py", "tests/test_pin_zip_members.py"],
    "certify/foreign/gym_env.py": ["tests/test_hostile_options.py", "tests/test_hostile_foreign.py"],
    "certify/foreign/locate.py": ["tests/test_hostile_options.py"],
    "certify/foreign/attacks.py": ["tests/test_threat_registry.py", "tests/test_hostile_options.py", "tests/test_foreign_cli.py",
                                   "tests/test_pin_foreign_and_scores.py"],
    "certify/foreign/report.py": ["tests/test_pin_union_bounds.py", "tests/test_hostile_options.py", "tests/test_foreign_cli.py"],
    "certify/foreign/vecnormalize.py": ["tests/test_pin_union_bounds.py", "tests/test_hostile_foreign.py", "tests/test_sb3_zip.py",
                                        "tests/test_pin_foreign_and_scores.py", "tests/test_pickle_walker_roundtrip.py"],
    "agents/checkpoint.py": ["tests/test_pin_checkpoint.py", "tests/test_pin_checkpoint_edges.py"],
}
# mutation operators left out, and why: bit and power operators on floats raise at once (a crash,
# never a silent wrong bound, so a test of them says nothing), and variable replacement or
# insertion and decorator removal multiply the mutants without modelling a realistic slip
EXCLUDED = [
    "core/ReplaceBinaryOperator_.*_(Pow|Mod|FloorDiv|RShift|LShift|BitOr|BitAnd|BitXor)",
    "core/ReplaceBinaryOperator_(Pow|Mod|FloorDiv|RShift|LShift|BitOr|BitAnd|BitXor)_.*",
    "core/ReplaceComparisonOperator_.*_(Is|IsNot|In|NotIn)",
    "core/ReplaceComparisonOperator_(Is|IsNot|In|NotIn)_.*",
    "core/VariableReplacer", "core/VariableInserter", "core/RemoveDecorator",
    "core/ReplaceUnaryOperator_.*_Invert", "core/ReplaceUnaryOperator_Invert_.*", "core/ReplaceUnaryOperator_Delete_Invert",
]


def _config(module: str, tests: list[str]) -> str:
    excluded = ", ".join(json.dumps(e) for e in EXCLUDED)
    return (f'[cosmic-ray]\nmodule-path = "{module}"\ntimeout = 120.0\nexcluded-modules = []\n'
            f'test-command = "{PYTEST} {" ".join(tests)}"\n\n[cosmic-ray.distributor]\nname = "local"\n\n'
            f"[cosmic-ray.filters.operators-filter]\nexclude-operators = [{excluded}]\n")  # fmt: skip


def _copy() -> Path:
    dest = Path(tempfile.mkdtemp(prefix="certify-mutation-"))
    ignore = shutil.ignore_patterns(".git", ".venv", "__pycache__", ".pytest_cache", ".hypothesis", "mutation_work*",
                                    "report", "runs", "out")  # fmt: skip
    for p in ROOT.iterdir():
        if p.name in (".git", ".venv"):
            continue
        if p.is_dir():
            shutil.copytree(p, dest / p.name, ignore=ignore)
        else:
            shutil.copy2(p, dest / p.name)
    return dest


def run_tests(work: Path, tests: list[str]) -> subprocess.CompletedProcess:
    """The fast tests `tests` run in the copy `work`, importing its modules (PYTHONPATH)."""
    return subprocess.run([*shlex.split(PYTEST), *tests], cwd=work, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(work)})  # fmt: skip


def _cr(tool: str, *args, cwd: Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).parent / tool
    env = {**os.environ, "PYTHONPATH": str(cwd), "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run([str(exe), *args], cwd=cwd, capture_output=True, text=True, env=env)


def _keep_sample(db: Path, n: int, seed: int) -> None:
    """Mark all but a seeded uniform sample of n of the mutants still to run as skipped."""
    import random
    import sqlite3

    con = sqlite3.connect(db)
    try:
        todo = sorted(r[0] for r in con.execute(
            "SELECT job_id FROM work_items WHERE job_id NOT IN (SELECT job_id FROM work_results)"))  # fmt: skip
        if len(todo) <= n:
            return
        keep = set(random.Random(seed).sample(todo, n))
        con.executemany("INSERT INTO work_results (worker_outcome, output, test_outcome, diff, job_id) "
                        "VALUES ('SKIPPED', 'not in the sample', NULL, NULL, ?)", [(j,) for j in todo if j not in keep])  # fmt: skip
        con.commit()
    finally:
        con.close()


def run_module(module: str, count_only: bool, sample: int | None = None, seed: int = 0) -> dict:
    work = _copy()
    try:
        (work / "cr.toml").write_text(_config(module, MODULES[module]))
        # the unmutated module must pass its tests here, or every mutant would count as killed
        base = run_tests(work, MODULES[module])
        if base.returncode:
            raise RuntimeError(f"{module}: its tests fail before any mutation:\n{base.stdout[-1500:]}")
        for step in (("cosmic-ray", "init", "cr.toml", "s.sqlite"), ("cr-filter-operators", "s.sqlite", "cr.toml")):
            r = _cr(*step, cwd=work)
            if r.returncode:
                raise RuntimeError(f"{' '.join(step)}: {r.stderr[-500:]}")
        if sample is not None:
            _keep_sample(work / "s.sqlite", sample, seed)
        t0 = time.perf_counter()
        if not count_only:
            r = _cr("cosmic-ray", "exec", "cr.toml", "s.sqlite", cwd=work)
            if r.returncode:
                raise RuntimeError(f"cosmic-ray exec: {r.stderr[-500:]}")
        dump = _cr("cosmic-ray", "dump", "s.sqlite", cwd=work).stdout.splitlines()
        items = [json.loads(line) for line in dump if line.strip()]
        return {"module": module, "items": items, "seconds": time.perf_counter() - t0}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _summary(res: dict, equivalent: list[dict]) -> dict:
    killed, survived, skipped, other = 0, [], 0, 0
    for item, result in res["items"]:
        if result is None:
            continue
        if result.get("worker_outcome") == "skipped":
            skipped += 1
            continue
        m = item["mutations"][0]
        where = {"module": res["module"], "line": m["start_pos"][0], "col": m["start_pos"][1],
                 "operator": m["operator_name"], "occurrence": m["occurrence"], "diff": result.get("diff", "")}  # fmt: skip
        if result.get("worker_outcome") != "normal":
            other += 1  # an abnormal run (a crash of the worker itself): counted as not killed
            survived.append({**where, "outcome": result.get("worker_outcome")})
        elif result.get("test_outcome") == "killed":
            killed += 1
        else:
            survived.append({**where, "outcome": result.get("test_outcome")})
    eq = [s for s in survived if _is_equivalent(s, equivalent)]
    alive = [s for s in survived if s not in eq]
    return {"module": res["module"], "killed": killed, "ran": killed + len(survived), "equivalent": len(eq),
            "survivors": alive, "skipped": skipped, "seconds": res["seconds"]}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modules", default=",".join(MODULES))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--count-only", action="store_true", help="count the mutants, run none")
    ap.add_argument("--sample", type=int, default=None, help="run a seeded sample of N mutants per module (an estimate)")
    ap.add_argument("--sample-seed", type=int, default=0)
    ap.add_argument("--rescore", action="store_true",
                    help="print mutation/last_run.json's scores again with mutation/equivalent.json as it is now")  # fmt: skip
    a = ap.parse_args()
    if a.rescore:
        return _rescore()
    mods = [m.strip() for m in a.modules.split(",")]
    unknown = [m for m in mods if m not in MODULES]
    if unknown:
        print(f"mutation: unknown module(s) {', '.join(unknown)}; choose from {', '.join(MODULES)}", file=sys.stderr)
        return 2
    eq_file = ROOT / "mutation" / "equivalent.json"
    equivalent = json.loads(eq_file.read_text()) if eq_file.exists() else []
    t0 = time.perf_counter()
    with ThreadPoolExecutor(a.jobs) as pool:
        results = list(pool.map(lambda m: run_module(m, a.count_only, a.sample, a.sample_seed), mods))
    rows = [_summary(r, equivalent) for r in results]
    if a.count_only:
        for r in results:
            n = sum(1 for _, res in r["items"] if not (res and res.get("worker_outcome") == "skipped"))
            print(f"{r['module']}: {n} mutants")
        return 0
    for row in rows:
        scored = row["ran"] - row["equivalent"]
        est = ""
        if a.sample is not None:
            lo, hi = _clopper_pearson(row["killed"], scored)
            est = f"; a sample of {a.sample}: 95% interval {100 * lo:.0f}-{100 * hi:.0f}%"
        print(f"{row['module']}: mutation score: {row['killed']} killed of {scored} "
              f"({100 * row['killed'] / max(scored, 1):.1f}%; {row['equivalent']} equivalent, {row['seconds']:.0f} s{est})")  # fmt: skip
        for s in row["survivors"]:
            print(f"    survived: {s['module']}:{s['line']}:{s['col']} {s['operator']} ({s['outcome']})")
    killed = sum(r["killed"] for r in rows)
    scored = sum(r["ran"] - r["equivalent"] for r in rows)
    print(f"mutation score: {killed} killed of {scored} ({100 * killed / max(scored, 1):.1f}%) in "
          f"{time.perf_counter() - t0:.0f} s")  # fmt: skip
    today = time.strftime("%Y-%m-%d")
    rows = [{**row, "date": today, **({"sample": a.sample, "sample_seed": a.sample_seed} if a.sample else {})} for row in rows]
    last = ROOT / "mutation" / ("last_sample.json" if a.sample is not None else "last_run.json")
    if last.exists():
        # a run over some modules keeps the others' last scores (each row carries its own date)
        prev = json.loads(last.read_text())
        ran = {r["module"] for r in rows}
        kept = [{**r, "date": r.get("date", prev["date"])} for r in prev["modules"] if r["module"] not in ran]
        rows = sorted(kept + rows, key=lambda r: list(MODULES).index(r["module"]))
    out = {"date": today, "modules": rows, "killed": sum(r["killed"] for r in rows),
           "scored": sum(r["ran"] - r["equivalent"] for r in rows)}  # fmt: skip
    tmp = last.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(out, indent=1) + "\n")
    tmp.replace(last)
    return 0


def _clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    from scipy.stats import beta

    a = (1 - level) / 2
    lo = 0.0 if k == 0 else float(beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a, k + 1, n - k))
    return lo, hi


def _is_equivalent(s: dict, equivalent: list[dict]) -> bool:
    # an entry may name the operator's occurrence (cosmic-ray's index of that mutation in the
    # module) where only one of a line's mutants by that operator is equivalent
    return any(e["module"] == s["module"] and e["line"] == s["line"] and e["operator"] == s["operator"]
               and e.get("occurrence", s.get("occurrence")) == s.get("occurrence") for e in equivalent)  # fmt: skip


def _rescore() -> int:
    run = json.loads((ROOT / "mutation" / "last_run.json").read_text())
    equivalent = json.loads((ROOT / "mutation" / "equivalent.json").read_text())
    killed = scored = 0
    for row in run["modules"]:
        eq = sum(_is_equivalent(s, equivalent) for s in row["survivors"])
        n = row["ran"] - row.get("equivalent", 0) - eq
        killed, scored = killed + row["killed"], scored + n
        print(f"{row['module']}: mutation score: {row['killed']} killed of {n} ({100 * row['killed'] / max(n, 1):.1f}%; "
              f"{row.get('equivalent', 0) + eq} equivalent; run {row.get('date', run['date'])})")  # fmt: skip
    print(f"mutation score: {killed} killed of {scored} ({100 * killed / max(scored, 1):.1f}%)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
