"""`certify report` end to end on a tiny budget, and its handling of bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # every test here runs the command (a report: minutes)


def certify(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "certify", *args], capture_output=True, text=True, cwd=ROOT)


HOSTILE = ("certify train `x`\n![x](/etc/hostname) <img src=x onerror=alert(1)> | cell | [link](file:///etc/passwd) "
           "evil\u202egnp.exe\u2066")


@pytest.fixture(scope="module")
def tiny_report(tmp_path_factory):
    """A tiny report on a copy of the shipped CurAd policy (with its stages) whose sidecar carries
    a hostile command string, run from an empty working folder."""
    import shutil

    base = tmp_path_factory.mktemp("rep")
    pol = base / "policy"
    shutil.copytree(ROOT / "policies" / "curad", pol)
    meta = json.loads((pol / "policy.json").read_text())
    meta["command"] = HOSTILE
    (pol / "policy.json").write_text(json.dumps(meta))
    work = base / "work"
    work.mkdir()
    out = work / "report"
    r = subprocess.run([sys.executable, "-m", "certify", "report", "--policy", str(pol), "--episodes", "4", "--attacks",
                        "dynamic,fixed:1,pgd:1", "--noise-policies", "2", "--no-lipsdp", "--quiet", "--out", str(out),
                        "--population-episodes", "40", "--smoothing", "gnss:0.5", "--smoothing-episodes", "100",
                        "--threats", "random,mad,fixed", "--threat-budgets", "0.5,1"],
                       capture_output=True, text=True, cwd=work)  # fmt: skip
    assert r.returncode == 0, r.stderr
    return out, r


def test_report_writes_nothing_outside_its_folder(tiny_report):
    out, _ = tiny_report
    assert sorted(p.name for p in out.parent.iterdir()) == ["report"]  # no .hypothesis, no staging left


def test_strings_from_the_checkpoint_cannot_inject_markdown_or_html(tiny_report):
    import base64

    out, _ = tiny_report
    md, page = (out / "report.md").read_text(), (out / "report.html").read_text()
    rep = json.loads((out / "report.json").read_text())
    assert rep["policy_meta"]["command"] == HOSTILE  # kept verbatim in the data
    import re

    prose = re.sub(r"(`+)(?!`).*?(?<!`)\1(?!`)", "", md)  # code spans render literally: look outside them
    assert "![x](" not in prose and "[link](" not in prose and "<img" not in prose
    trained = next(line for line in md.splitlines() if "trained by" in line)
    assert "hostname" in trained  # the newline did not split the bullet
    assert page.count("<img") == len(rep["figures"])  # only this run's figures are embedded
    assert "onerror" not in page.replace("onerror=alert(1)&gt;", "")  # present only as escaped text
    hostname = Path("/etc/hostname")
    if hostname.exists() and hostname.read_bytes().strip():
        assert base64.b64encode(hostname.read_bytes()).decode() not in page


def test_bidirectional_controls_from_the_checkpoint_are_written_out_not_rendered(tiny_report):
    out, r = tiny_report
    for text in ((out / "report.md").read_text(), (out / "report.html").read_text(), r.stdout):
        assert "\u202e" not in text and "\u2066" not in text
    assert "evil<U+202E>gnp.exe<U+2066>" in (out / "report.md").read_text()


def test_every_statistical_term_holds_together_at_the_report_wide_delta(tiny_report):
    """The default --delta 0.05 is report-wide: m statements (Rad_K, three per certificate, one per
    smoothing row), each at δ/m, named on every statistical term (rad_K and concentration_sound
    included), so that all of them hold together with probability >= 0.95."""
    out, _ = tiny_report
    rep = json.loads((out / "report.json").read_text())
    m = 1 + 3 * len(rep["certificates"]) + len(rep["smoothing"])
    stat = [t for c in rep["certificates"] for t in c["terms"] if t["kind"] == "statistical"]
    stat += [t for row in rep["smoothing"] for t in row["terms"] if t["kind"] == "statistical"]
    ids = {t["id"] for t in stat}
    assert {"rad_K", "concentration_sound", "return_lower_bound", "smoothed_return_lower_bound"} <= ids
    for t in stat:
        assert t["params"]["delta"] == pytest.approx(0.05 / m) and t["params"]["statements"] == m, t["id"]
        assert f"δ/{m}" in t["note"]
    assert rep["rademacher"]["delta"] == pytest.approx(0.05 / m)
    assert all(row["delta"] == pytest.approx(0.05 / m) for row in rep["smoothing"])
    assert f"split over the report's {m} statistical statements" in rep["union_bound"]


def test_the_report_names_what_each_certificate_covers_and_which_return(tiny_report):
    out, _ = tiny_report
    rep = json.loads((out / "report.json").read_text())
    md = (out / "report.md").read_text()
    gnss = next(row for row in rep["smoothing"] if row["threat"] == "gnss")
    assert "fixed for the whole episode" in gnss["covers"] and "changes during the episode is not covered" in gnss["covers"]
    assert "any attacker" not in md
    # four TD episodes a side: the bootstrap's coverage is not established there, and it says so
    for c in rep["certificates"]:
        up = next(t for t in c["terms"] if t["id"] == "delta_A_upper")
        assert up["params"]["coverage_established"] is False and "COVERAGE NOT ESTABLISHED" in up["note"]
    # pgd:1's per-step ball spends far more total ℓ2 than the obs budgets: said beside the table
    assert rep["pgd_total_l2"]["pgd:1"]["at_mean_steps"] > rep["pgd_total_l2"]["pgd:1"]["per_step"]
    assert "undiscounted return" in md and "discounted returns" in md


def test_the_telescoping_numbers_recompute_from_the_samples_independently(tiny_report):
    from scipy.stats import wasserstein_distance

    out, _ = tiny_report
    rep = json.loads((out / "report.json").read_text())
    td = np.load(out / "td_samples.npz")
    gamma, H = rep["gamma"], rep["horizon"]
    z_h = (1 - gamma**H) / (1 - gamma)

    def occupancy(key):
        d, lengths = td[f"td_telescoping__{key}"], td[f"td_telescoping_lengths__{key}"]
        vals, wts, start = [], [], 0
        for T in lengths:
            vals += list(d[start:start + T]) + [0.0]
            wts += list(gamma ** np.arange(T) / z_h) + [(gamma**T - gamma**H) / (1 - gamma) / z_h]
            start += T
        return np.array(vals), np.array(wts) / len(lengths)

    ref = rep["reference_condition"].replace(":", "_")
    vk, wk = occupancy(ref)
    for cert in rep["certificates"]:
        key = cert["attack"].replace(":", "_")
        t = {x["id"]: x["value"] for x in cert["terms"]}
        va, wa = occupancy(key)
        dv0 = abs(td[f"v0__{key}"].mean() - td[f"v0__{ref}"].mean())
        assert t["telescoping_mean_form"] == pytest.approx(dv0 + z_h * abs(va @ wa - vk @ wk), rel=1e-9, abs=1e-9)
        assert t["telescoping_w1"] == pytest.approx(dv0 + z_h * wasserstein_distance(va, vk, wa, wk), rel=1e-6)
        gap = abs(td[f"returns__{key}"].mean() - td[f"returns__{ref}"].mean())
        assert cert["observed_gap"] == pytest.approx(gap, rel=1e-12)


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
    from certify.stats.wasserstein import w1

    out, _ = tiny_report
    rep = json.loads((out / "report.json").read_text())
    kinds = {"exact", "statistical", "asymptotic (bootstrap; outside the union bound)", "estimate", "sound upper bound",
             "rests on an unproved step"}
    td = np.load(out / "td_samples.npz")
    for cert in rep["certificates"]:
        assert {t["kind"] for t in cert["terms"]} <= kinds
        delta = next(t["value"] for t in cert["terms"] if t["id"] == "delta_A")
        key = cert["attack"].replace(":", "_")
        ref = rep["reference_condition"].replace(":", "_")
        assert delta == pytest.approx(w1(td[f"td_paper__{key}"], td[f"td_paper__{ref}"]), rel=1e-9)
        assert len({t["id"] for t in cert["terms"]}) == len(cert["terms"])
    assert rep["telescoping_identity_max_error"] < 1e-5
    assert rep["local_bounds_auto_lirpa"]["actor_pre_tanh"]["contained"]
    assert rep["local_bounds_auto_lirpa"]["critic_at_zero_action"]["contained"]


def test_the_strongest_threat_within_each_budget_is_certified_beside_the_per_threat_rows(tiny_report):
    from certify.report.suite import condition_of

    out, r = tiny_report
    rep = json.loads((out / "report.json").read_text())
    suite = rep["attack_suite"]
    certified = {c["attack"] for c in rep["certificates"]} | {rep["reference_condition"]}
    seen = []
    for b in sorted(suite["budgets"], key=float):
        entry = suite["budgets"][b]
        assert {t["kind"] for t in entry["threats"]} == {"random", "mad", "fixed"}
        seen += entry["threats"]
        assert entry["strongest_return_mean"] == min(t["return_mean"] for t in seen)  # envelope over budgets <= b
        assert condition_of(entry["strongest"]).spec() in certified
        assert f"strongest {entry['strongest']}" in r.stdout
    assert suite["seeds"][0] > rep["episodes"]  # chosen on seeds the certificate does not use
    md = (out / "report.md").read_text()
    assert "The attack suite" in md and "mad:0.5" in md
    assert "| attacker model |" in md and "| causal |" in md and "oracle = re-flies" in md


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--policy", "does/not/exist"], "no checkpoint"),
        (["--attacks", "laser:3"], "unknown threat"),
        (["--threats", "random,laser"], "unknown threat"),
        (["--threat-budgets", "1,x"], "--threat-budgets"),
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
    from certify.bounds import lipschitz as lip

    layers = lip.critic_state_layers(load_policy(ROOT / "policies" / "ddpg").critic)
    sdp = lip.lipsdp_neuron(layers, eps=1e-3)
    low = lip.empirical_lower_bound(layers, np.zeros((0, 9)), -15 * np.ones(9), 15 * np.ones(9), starts=64, steps=20)
    assert low.value <= sdp.value < lip.product_of_norms(layers).value


def _browser() -> str | None:
    import shutil

    return next((b for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)


def test_report_html_renders_in_a_real_browser_leading_with_its_answer(tiny_report, tmp_path):
    """Headless Chromium (installed by `make test-slow` where apt can): the page's DOM after
    rendering opens with the answer section, it carries its figures inline, and a screenshot of
    the first screen is not blank."""
    browser = _browser()
    if browser is None:
        pytest.skip("no Chromium on this machine (make test-slow installs it where apt-get can)")
    out, _ = tiny_report
    url = (out / "report.html").as_uri()
    flags = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1280,900",
             f"--user-data-dir={tmp_path / 'profile'}"]  # fmt: skip
    dom = subprocess.run([*flags, "--dump-dom", url], capture_output=True, text=True, timeout=120).stdout
    headings = [h.split(">", 1)[1].split("<", 1)[0] for h in dom.split("<h2")[1:]]
    assert headings and headings[0].startswith("The answer"), headings[:3]
    images = [t.split(' src="', 1)[1].split('"', 1)[0] for t in dom.split("<img")[1:]]
    assert images and all(i.startswith("data:image/png;base64,") for i in images)  # the page carries its figures
    shot = tmp_path / "first_screen.png"
    subprocess.run([*flags, f"--screenshot={shot}", url], capture_output=True, timeout=120)
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)  # (900, 1280, channels), floats in [0, 1]
    assert img.shape[:2] == (900, 1280)
    ink = (img[..., :3].mean(axis=-1) < 0.5).mean()  # share of dark pixels: text and table rules
    assert 0.01 < ink < 0.5, ink
