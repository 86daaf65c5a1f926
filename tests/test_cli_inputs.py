"""Bad command-line values: one line on stderr, exit 2, nothing run or written."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from certify.cli import arg_types as T
from certify.cli.main import build_parser

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "args",
    [
        ["report", "--episodes", "1e9"],
        ["report", "--episodes", "1000000000"],
        ["report", "--seed", "-1"],
        ["report", "--noise-policies", "-1"],
        ["report", "--delta", "1"],
        ["report", "--delta", "nan"],
        ["report", "--density", "0"],
        ["report", "--attacks", ","],
        ["report", "--attacks", "pgd:1,,dynamic"],
        ["report", "--attacks", "laser:3"],
        ["report", "--smoothing", "gnss:0"],
        ["attack", "--policy", "policies/ddpg", "--threats", "sarsa", "--out", "o", "--adversary-cache", "o/c"],
        ["sweep", "--methods", "DDPG", "--episodes", "7", "--block", "4", "--store", "o"],
        ["sweep", "--methods", "DDPG", "--threats", "laser:1", "--store", "o"],
        ["train", "ddpg", "--seeds", "0,1", "--from", "x", "--out", "o"],
        ["report", "--smoothing", "laser:1"],
        ["report", "--smoothing", "gnss:1;gnss:2"],
        ["report", "--bootstrap-resamples", "100"],
        ["report", "--population-episodes", "1"],
        ["evaluate", "--policy", "policies/ddpg", "--out", "o", "--densities", "1,,2"],
        ["evaluate", "--policy", "policies/ddpg", "--out", "o", "--densities", "9"],
        ["evaluate", "--policy", "policies/ddpg", "--out", "o", "--bias", "inf"],
        ["evaluate", "--policy", "policies/ddpg", "--out", "o", "--jobs", "0"],
        ["compare", "--out", "o", "--biases", ",1"],
        ["compare", "--out", "o", "--policies", "x"],
        ["forgetting", "--policy", "policies/ddpg", "--eps", "0:1e9:1e-9"],
        ["forgetting", "--policy", "policies/ddpg", "--eps", "5:1:1"],
        ["forgetting", "--policy", "policies/ddpg", "--repeats", "0"],
        ["train", "ar", "--alpha", "2", "--out", "o"],
        ["train", "ddpg", "--out", "o", "--resume", "--force"],
        ["train", "curad", "--out", "o", "--eps-max", "-1"],
        ["rollout", "--attacks", "none,,fixed"],
        ["proofs", "--max-examples", "0"],
        ["verify", "--patterns", "0,0", "--out", "o"],
        ["verify", "--out", ""],
        ["report", "--out", " "],
        ["sweep", "--methods", "DDPG", "--store", ""],
        ["compare", "--out", "o", "--results", ""],
        ["attack", "--policy", "policies/ddpg", "--out", "o", "--adversary-cache", ""],
        ["evaluate", "--policy", "policies/ddpg", "--out", "o", "--densities", "1,4,1"],
        ["sweep", "--methods", "DDPG,DDPG", "--store", "o"],
        ["sweep", "--methods", "DDPG", "--seeds", "0,00", "--store", "o"],
        ["compare", "--out", "o", "--biases", "1,1.0"],
        ["report", "--attacks", "none,none"],
        ["report", "--smoothing", "gnss:1,1"],
        ["forgetting", "--policy", "policies/ddpg", "--eps", "0:1e-9:1e-11"],
        # an option the rest of the line makes moot: refused, not silently dropped
        ["verify", "--patterns", "1", "--address", "10.0.0.1:6379", "--out", "o"],
        ["sweep", "--methods", "DDPG", "--address", "auto", "--store", "o"],
        ["train", "ddpg", "--jobs", "2", "--out", "o"],
        ["train", "ddpg", "--backend", "ray", "--out", "o"],
        ["train", "ddpg", "--eps0", "1", "--out", "o"],
        ["train", "sa", "--attacker", "policies/ddpg", "--out", "o"],
        ["train", "ddpg", "--kappa", "1", "--out", "o"],  # verifiable's
        ["train", "sa", "--tube-radius", "0.3", "--out", "o"],
        ["train", "curad", "--planner-margin", "0.5", "--out", "o"],  # its env is its source's
        ["train", "verifiable", "--kappa", "-1", "--out", "o"],
        ["train", "curad", "--alpha", "0.2", "--from", "policies/ar", "--out", "o"],
        ["train", "ddpg", "--jobs", "1", "--out", "o"],  # named, though at its default
        ["evaluate", "--policy", "policies/ddpg", "--attack", "dynamic", "--bias", "2", "--out", "o"],
        ["evaluate", "--policy", "policies/ddpg", "--attack", "none", "--bia=2", "--out", "o"],  # abbreviated
        ["monitor", "--policy", "policies/ddpg", "--tolerance", "3", "--out", "o"],  # removed with eq. 41's threshold
        ["train", "ddpg", "--seeds", "0,1", "--seed", "3", "--out", "o"],
        ["rollout", "--attacks", "none,dynamic", "--bias", "2"],
        ["sweep", "--policies", "a=policies/ddpg,a=policies/sa", "--store", "o"],  # one name twice
        ["sweep", "--policies", "../x=policies/ddpg", "--store", "o"],
        ["compare", "--policies", "two words=policies/ddpg", "--out", "o"],
        ["compare", "--policies", "x" * 65 + "=policies/ddpg", "--out", "o"],
        ["report", "--threats", "none", "--threat-budgets", "1,2", "--out", "o"],
        ["report", "--smoothing", "none", "--smoothing-episodes", "200", "--out", "o"],
        ["report", "--threats", "random", "--adversary-cache", "c", "--out", "o"],
        ["attack", "--policy", "policies/ddpg", "--threats", "random", "--attacker", "policies/ddpg", "--out", "o"],
        ["attack", "--policy", "policies/ddpg", "--threats", "fixed", "--adversary-cache", "c", "--out", "o"],
        ["compare", "--threats", "none", "--budgets", "1,2", "--out", "o"],
        ["compare", "--threats", "none", "--attack-density", "2", "--out", "o"],
    ],
)
def test_bad_values_are_refused_in_one_line_with_status_2(tmp_path, args):
    r = subprocess.run([sys.executable, "-m", "certify", *args], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("certify: error:") and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert not (ROOT / "o").exists()


def test_a_negative_list_value_is_told_how_to_write_it_and_then_taken(tmp_path):
    r = subprocess.run([sys.executable, "-m", "certify", "verify", "--start", "-1,2,3", "--out", "o"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)  # fmt: skip
    assert r.returncode == 2 and "--option=-1,2,3" in r.stderr and r.stderr.count("\n") == 1, r.stderr
    args = build_parser().parse_args(["verify", "--start=-1,2,3", "--out", "o"])
    assert args.start == [-1.0, 2.0, 3.0]


def test_validators_accept_what_they_should():
    assert T.densities("1,4,8") == [1, 4, 8]
    assert T.eps_grid()("1:2:0.25") == [1.0, 1.25, 1.5, 1.75, 2.0]
    assert T.eps_grid()("0.5,3") == [0.5, 3.0]
    assert T.probability("0.05") == 0.05
    assert T.smoothing_budgets("gnss:0.25,1;obs:2") == {"gnss": [0.25, 1.0], "obs": [2.0]}
    assert T.smoothing_budgets("none") == {}
    with pytest.raises(argparse.ArgumentTypeError):
        T.int_in(1, 3)("3.0")
    assert T.float_list(-1, 1, max_items=3, distinct=False)("0.5,0.5,0.5") == [0.5, 0.5, 0.5]  # a point's coordinates
    parser = build_parser()
    assert parser.parse_args(["verify", "--start", "1,1,1", "--out", "o"]).start == [1.0, 1.0, 1.0]


def test_every_numeric_option_has_a_bounded_validator():
    """No option that takes a number is parsed with a bare int/float (the unbounded kind)."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        for a in p._actions:
            assert a.type not in (int, float), f"certify {name} {a.option_strings}: unbounded {a.type.__name__}"


def test_python_dash_m_certify_cli_runs_the_cli():
    r = subprocess.run([sys.executable, "-m", "certify.cli", "proofs", "--max-examples", "0"], capture_output=True,
                       text=True, cwd=ROOT, timeout=60)  # fmt: skip
    assert r.returncode == 2 and "max-examples" in r.stderr


def test_shipped_policies_missing_is_one_line_naming_the_fix(tmp_path):
    r = subprocess.run([sys.executable, "-m", "certify", "attack", "--policy", str(ROOT / "policies" / "ddpg"),
                        "--threats", "transfer", "--out", str(tmp_path / "o")], capture_output=True, text=True, cwd=ROOT,
                       env={**__import__("os").environ, "CERTIFY_POLICIES": str(tmp_path / "none")}, timeout=120)  # fmt: skip
    assert r.returncode == 2 and "CERTIFY_POLICIES" in r.stderr and r.stderr.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_no_library_call_leaves_torch_on_another_thread_count():
    """Library entry points run torch single-threaded (same numbers on any machine) and give the
    caller's thread count back."""
    import torch

    from certify.cli.compare import _trajectory
    from certify.runner.sweep import EvalJob, run_job
    from common.torch_threads import single_threaded

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        seen = []

        from threadpoolctl import threadpool_info

        def blas():
            return sorted({p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"})

        outside = blas()

        @single_threaded()
        def probe():
            seen.append((torch.get_num_threads(), blas()))

        probe()
        # one BLAS thread inside (two workers each with a BLAS thread per core ran 1.20x, not 1.74x)
        assert seen == [(1, [1] if outside else [])] and torch.get_num_threads() == 2 and blas() == outside
        run_job(EvalJob(str(ROOT / "policies" / "ddpg"), "DDPG", "fixed:1", 1, 0, 0, 2, True))
        assert torch.get_num_threads() == 2
        _trajectory(str(ROOT / "policies" / "ddpg"), 1, 0)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_an_unknown_env_backend_in_the_environment_is_one_line_before_any_work(tmp_path):
    r = subprocess.run([sys.executable, "-m", "certify", "rollout", "--episodes", "1", "--json", str(tmp_path / "m.json")],
                       capture_output=True, text=True, cwd=ROOT, timeout=60,
                       env={**__import__("os").environ, "CERTIFY_ENV_BACKEND": "cuda"})  # fmt: skip
    assert r.returncode == 2 and "CERTIFY_ENV_BACKEND" in r.stderr and r.stderr.count("\n") == 1
    assert not (tmp_path / "m.json").exists()


@pytest.mark.parametrize("argv", [
    ["sweep", "--policies", "F=policies/fixed_action", "--threats", "none,momentum:1", "--densities", "1", "--episodes", "2",
     "--block", "2", "--store", "{tmp}/store"],
    ["evaluate", "--policy", "policies/fixed_action/seed_0", "--attack", "critic:1", "--densities", "1", "--episodes", "2",
     "--out", "{tmp}/ev"],
])  # fmt: skip
def test_a_threat_the_policy_cannot_face_is_refused_in_one_line_before_any_job(tmp_path, argv):
    r = subprocess.run([sys.executable, "-m", "certify", *[a.replace("{tmp}", str(tmp_path)) for a in argv]], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "needs the policy's Q-function" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "store").exists() and not (tmp_path / "ev").exists()  # nothing started
