"""Wall time of `certify report` with its defaults on the shipped policy (target: at most 180 s).

The baseline beside it is the same report without LipSDP (`--no-lipsdp`), to show what the SDPs
cost. Both runs write to a temporary folder. Extra arguments (e.g. `--policy policies/ar_alpha0.1`)
are passed to both runs.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time


def run(*extra: str) -> float:
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "certify", "report", "--quiet", "--out", f"{d}/r", *extra], check=True,
                       stdout=subprocess.DEVNULL)  # fmt: skip
        return time.perf_counter() - t0


def main() -> None:
    extra = sys.argv[1:]
    full = run(*extra)
    base = run("--no-lipsdp", *extra)
    print(
        f"certify report (defaults): {full:.1f} s (target <= 180 s); without LipSDP {base:.1f} s; "
        f"ratio {full / base:.2f}"
    )


if __name__ == "__main__":
    main()
