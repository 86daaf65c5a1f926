"""`certify report` end to end on a tiny budget, and its handling of bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def certify(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "certify", *args], capture_output=True, text=True, cwd=ROOT)


@pytest.fixture(scope="module")
def tiny_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("rep") / "report"
    r = certify("report", "--episodes", "4", "--attacks", "dynamic,fixed:1,pgd:1", "--noise-policies", "2",
                "--no-lipsdp", "--quiet", "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    return out, r


def test_report_writes_every_artifact(tiny_report):
    out, r = tiny_report
    for name in ("report.md", "report.html", "report.json", "td_samples.npz"):
        assert (out / name).stat().st_size > 0
    rep = json.loads((out / "report.json").read_text())
    for fig in rep["figures"].values():
        assert (out / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "data:image/png;base64," in (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    assert all(f in md for f in rep["figures"].values())
    assert "dynamic" in r.stdout and "telesc" in r.stdout  # the terminal summary table


def test_every_term_is_labelled_and_the_samples_recompute_delta(tiny_report):
    from certify.wasserstein import w1

    out, _ = tiny_report
    rep = json.loads((out / "report.json").read_text())
    kinds = {"exact", "statistical", "estimate", "sound upper bound", "rests on an unproved step"}
    td = np.load(out / "td_samples.npz")
    for cert in rep["certificates"]:
        assert {t["kind"] for t in cert["terms"]} <= kinds
        delta = next(t["value"] for t in cert["terms"] if t["name"].startswith("delta_A"))
        key = cert["attack"].replace(":", "_")
        ref = rep["reference_condition"].replace(":", "_")
        assert delta == pytest.approx(w1(td[f"td_paper__{key}"], td[f"td_paper__{ref}"]), rel=1e-9)
        assert cert["bounds"]["telescoping"]["verdict"] == "held"
    assert rep["telescoping_identity_max_error"] < 1e-5
    assert rep["local_bounds_auto_lirpa"]["actor_pre_tanh"]["contained"]


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--policy", "does/not/exist"], "no checkpoint"),
        (["--attacks", "laser:3"], "unknown attack"),
        (["--episodes", "0"], "--episodes"),
        (["--policy", "README.md"], "--policy"),
    ],
)
def test_bad_input_gets_one_line_and_status_2_and_writes_nothing(tmp_path, args, needle):
    out = tmp_path / "rep"
    r = certify("report", *args, "--out", str(out), "--quiet")
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and needle in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()
    assert not list(tmp_path.iterdir())  # no half-written temporary folder either


def test_lipsdp_on_a_trained_2x128_critic_is_between_the_lower_bound_and_the_product():
    from agents.checkpoint import load_policy
    from certify import lipschitz as lip

    layers = lip.critic_state_layers(load_policy(ROOT / "policies" / "ddpg").critic)
    sdp = lip.lipsdp_neuron(layers, eps=1e-3)
    low = lip.empirical_lower_bound(layers, np.zeros((0, 9)), -15 * np.ones(9), 15 * np.ones(9), starts=64, steps=20)
    assert low.value <= sdp.value < lip.product_of_norms(layers).value
