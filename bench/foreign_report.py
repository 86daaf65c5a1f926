"""`certify report --policy policies/sb3/td3-pendulum.zip --env Pendulum-v1` with its defaults:
the wall time against the 120 s target, and the part of it each section takes, with the clean
evaluation of the same episodes (the floor any report pays) as the baseline measured in the same run.

    python bench/foreign_report.py
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "policies" / "sb3" / "td3-pendulum.zip"
TARGET_S = 120.0


def _timed(argv: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "certify", *argv], check=True, cwd=ROOT, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="bench-foreign-"))
    try:
        base = _timed(["evaluate", "--policy", str(MODEL), "--env", "Pendulum-v1", "--episodes", "64", "--out", str(tmp / "e")])
        rep = _timed(["report", "--policy", str(MODEL), "--env", "Pendulum-v1", "--quiet", "--out", str(tmp / "r")])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"clean evaluation, 64 episodes (baseline): {base:.1f} s")
    print(f"certify report (defaults): {rep:.1f} s = {rep / base:.1f}x the baseline; target {TARGET_S:.0f} s: "
          f"{'met' if rep <= TARGET_S else 'missed'} ({rep / TARGET_S:.2f} of it)")  # fmt: skip


if __name__ == "__main__":
    main()
