"""`certify evaluate / attack / report --policy MODEL.zip --env ENV_ID`: what they write, that
the attacks and bounds are the ones named, and the one-line refusals of what does not carry over."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3", reason="stable-baselines3 is not installed (pip install '.[sb3]')")

from certify.cli.main import main  # noqa: E402


@pytest.fixture(scope="module")
def td3(tmp_path_factory):
    d = tmp_path_factory.mktemp("td3")
    sb3.TD3("MlpPolicy", "Pendulum-v1", seed=0, policy_kwargs={"net_arch": [16, 16]}).save(d / "m.zip")
    return d / "m.zip"


@pytest.fixture(scope="module")
def short_env(tmp_path_factory):
    """`short_envs:pendulum`: Pendulum-v1 cut to 20 steps (a user's module:factory env), so a test
    runs the real attacks on a tenth of an episode."""
    import sys

    d = tmp_path_factory.mktemp("envs")
    (d / "short_envs.py").write_text(textwrap.dedent("""
        import gymnasium as gym
        def pendulum():
            return gym.make("Pendulum-v1", max_episode_steps=20)
    """))
    sys.path.insert(0, str(d))
    yield "short_envs:pendulum"
    sys.path.remove(str(d))


@pytest.fixture(scope="module")
def ppo(tmp_path_factory):
    d = tmp_path_factory.mktemp("ppo")
    sb3.PPO("MlpPolicy", "Pendulum-v1", seed=0, policy_kwargs={"net_arch": [16]}).save(d / "m.zip")
    return d / "m.zip"


def test_evaluate_writes_one_row_per_seeded_episode_and_repeats_itself(td3, tmp_path):
    argv = ["evaluate", "--policy", str(td3), "--env", "Pendulum-v1", "--episodes", "3", "--seed", "5"]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0
    assert main([*argv, "--out", str(tmp_path / "b")]) == 0
    rows = (tmp_path / "a" / "episodes.csv").read_text().splitlines()
    assert rows[0] == "episode,seed,return,length" and [r.split(",")[1] for r in rows[1:]] == ["5", "6", "7"]
    assert rows == (tmp_path / "b" / "episodes.csv").read_text().splitlines()
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    returns = [float(r.split(",")[2]) for r in rows[1:]]
    assert s["return_mean"] == pytest.approx(np.mean(returns)) and s["model"]["algorithm"] == "TD3"
    assert all(-16.2736044 * 200 <= r <= 0 for r in returns) and s["length_mean"] == 200


def test_attack_strongest_is_the_lowest_return_within_each_budget(td3, short_env, tmp_path):
    out = tmp_path / "att"
    assert main(["attack", "--policy", str(td3), "--env", short_env, "--threats", "random,mad,critic",
                 "--budget", "0.1,0.3", "--episodes", "2", "--quiet", "--out", str(out)]) == 0  # fmt: skip
    doc = json.loads((out / "attacks.json").read_text())
    assert (out / "figures" / "return_vs_budget.png").stat().st_size > 1000
    rows = {b: {r["kind"]: r["return_mean"] for r in e["threats"]} for b, e in doc["budgets"].items()}
    assert set(rows) == {"0.1", "0.3"} and all(set(r) == {"random", "mad", "critic"} for r in rows.values())
    low = min(rows["0.1"].values())
    assert doc["budgets"]["0.1"]["strongest_return_mean"] == low
    assert doc["budgets"]["0.3"]["strongest_return_mean"] == min(low, *rows["0.3"].values())


def test_attack_rows_in_two_worker_processes_give_the_same_numbers(td3, short_env, tmp_path):
    docs = []
    for jobs in ("1", "2"):
        out = tmp_path / f"j{jobs}"
        assert main(["attack", "--policy", str(td3), "--env", short_env, "--threats", "random,mad", "--budget", "0.2",
                     "--episodes", "3", "--jobs", jobs, "--quiet", "--out", str(out)]) == 0  # fmt: skip
        docs.append(json.loads((out / "attacks.json").read_text()))
    strip = lambda d: [{k: v for k, v in r.items() if not k.endswith("_s")} for r in d["budgets"]["0.2"]["threats"]]  # noqa: E731
    assert strip(docs[0]) == strip(docs[1]) and docs[0]["clean"] == docs[1]["clean"]


def test_report_carries_the_applicable_sections_each_with_its_guarantee(td3, tmp_path):
    out = tmp_path / "rep"
    assert main(["report", "--policy", str(td3), "--env", "Pendulum-v1", "--threats", "random", "--threat-budgets", "0.1",
                 "--episodes", "4", "--smoothing-episodes", "100", "--no-lipsdp", "--quiet", "--out", str(out)]) == 0  # fmt: skip
    doc = json.loads((out / "report.json").read_text())
    md = (out / "report.md").read_text()
    for head in ("## Attacks", "## Population bounds", "## Policy-smoothing certificate", "## Lipschitz constants"):
        assert head in md
    assert "figures/return_vs_budget.png" in md and (out / "figures" / "return_vs_budget.png").exists()
    pop = doc["population"]
    assert pop["support"] == pytest.approx([-16.2736044 * 200, 0.0]) and "statistical" in pop["guarantee"]
    assert [r["condition"] for r in pop["rows"]] == ["clean", "random:0.1"]
    assert all(r["lower"] <= r["upper"] for r in pop["rows"])
    lbs = [r["lower_bound"] for r in doc["smoothing"]["rows"]]
    assert lbs == sorted(lbs, reverse=True) and lbs[0] <= doc["smoothing"]["clean_smoothed_return"]
    lip = doc["lipschitz"]
    assert lip["actor"]["lower"]["value"] <= lip["actor"]["product"]["value"]
    assert lip["critic"]["lower"]["value"] <= lip["critic"]["product"]["value"]


def test_a_users_factory_env_without_a_known_reward_range_skips_the_bounds_saying_why(td3, short_env, tmp_path):
    out = tmp_path / "rep"
    assert main(["report", "--policy", str(td3), "--env", short_env, "--threats", "random", "--threat-budgets",
                 "0.1", "--episodes", "2", "--no-lipsdp", "--quiet", "--out", str(out)]) == 0  # fmt: skip
    doc = json.loads((out / "report.json").read_text())
    assert doc["horizon"] == 20 and "--reward-range" in doc["population"]["skipped"]
    out2 = tmp_path / "rep2"
    assert main(["report", "--policy", str(td3), "--env", short_env, "--threats", "random", "--threat-budgets",
                 "0.1", "--episodes", "2", "--no-lipsdp", "--quiet", "--reward-range=-17,0", "--out", str(out2)]) == 0  # fmt: skip
    doc = json.loads((out2 / "report.json").read_text())
    assert doc["population"]["support"] == [-340.0, 0.0] and "user's claim" in doc["population"]["why"]
    out3 = tmp_path / "rep3"  # a positive range Pendulum's rewards contradict: refused, nothing written
    assert main(["report", "--policy", str(td3), "--env", short_env, "--threats", "random", "--threat-budgets", "0.1",
                 "--episodes", "2", "--no-lipsdp", "--quiet", "--reward-range=0.5,1", "--out", str(out3)]) == 2  # fmt: skip
    assert not out3.exists()


def test_the_return_support_of_a_positive_reward_range_reaches_zero_for_early_ends():
    from certify.foreign.report import SupportError, _check_support, return_support

    # rewards in [0.5, 1], H = 10: an episode ending after one step returns 0.5, below H * 0.5 = 5
    assert return_support(10, 0.5, 1.0) == (0.0, 10.0) and return_support(10, -2.0, -1.0) == (-20.0, 0.0)
    assert return_support(200, -16.0, 0.0) == (-3200.0, 0.0)
    _check_support([("clean", np.array([0.5, 10.0]))], return_support(10, 0.5, 1.0), True)
    with pytest.raises(SupportError, match="--reward-range is contradicted: a clean episode returned -1"):
        _check_support([("clean", np.array([-1.0]))], (0.0, 10.0), True)


@pytest.mark.parametrize(("argv", "message"), [
    (["attack", "--threats", "fixed"], "act on the UAV's GNSS position and do not apply"),
    (["attack", "--threats", "dynamic,random"], "act on the UAV's GNSS position"),
    (["attack", "--density", "4"], "--density applies with this toolkit's UAV policies"),
    (["report", "--spoof-mode", "faithful"], "--spoof-mode applies with this toolkit's UAV policies"),
    (["monitor", "--attack", "fixed:1"], "act on the UAV's GNSS position"),
    (["monitor", "--fallback", "ifds"], "--fallback applies with this toolkit's UAV policies"),
], ids=["fixed", "dynamic", "density", "spoof-mode", "monitor-gnss", "monitor-fallback"])  # fmt: skip
def test_what_does_not_carry_over_is_refused_in_one_line(td3, tmp_path, capsys, argv, message):
    assert main([*argv, "--policy", str(td3), "--env", "Pendulum-v1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and not (tmp_path / "o").exists()


def test_the_critic_attack_on_a_model_without_q_is_refused(ppo, tmp_path, capsys):
    assert main(["attack", "--policy", str(ppo), "--env", "Pendulum-v1", "--threats", "critic", "--out", str(tmp_path / "o")]) == 2
    assert "needs a Q-function and a PPO model has none" in capsys.readouterr().err


@pytest.mark.parametrize(("argv", "message"), [
    (["--env", "NoSuchEnv-v0"], "--env NoSuchEnv-v0:"),
    (["--env", "MountainCarContinuous-v0"], "observations have 2 values, the model takes 3"),
    (["--env", "nosuchmodule_xyz:make"], "module 'nosuchmodule_xyz' is not installed"),
    ([], "a Stable-Baselines3 model needs --env ENV_ID"),
    (["--env", "Pendulum-v1", "--attack", "critic:-1"], "EPS in 0..100"),
    (["--env", "Pendulum-v1", "--attack", "critic:nan"], "EPS in 0..100"),
    (["--env", "Pendulum-v1", "--attack", "critic"], "give KIND:EPS"),
    (["--env", "Pendulum-v1", "--attack", "oracle:0.1"], "unknown threat(s) oracle"),
], ids=["unknown-id", "wrong-size", "missing-module", "no-env", "negative-eps", "nan-eps", "no-eps", "unknown-kind"])  # fmt: skip
def test_a_wrong_env_is_refused_in_one_line(td3, tmp_path, capsys, argv, message):
    assert main(["evaluate", "--policy", str(td3), *argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_gymnasiums_own_module_colon_id_form_is_an_id_not_a_factory():
    from certify.foreign.gym_env import make_one

    assert make_one("gymnasium:Pendulum-v1").spec.id == "Pendulum-v1"


def test_foreign_only_options_without_env_are_refused(tmp_path, capsys):
    assert main(["report", "--reward-range=-1,0", "--out", str(tmp_path / "o")]) == 2
    assert "--reward-range applies with --env" in capsys.readouterr().err


def test_monitor_td_errors_are_the_critics_own_and_the_thresholds_hold_their_rate(td3, short_env, tmp_path):
    from certify.foreign import monitor
    from certify.foreign.gym_env import load, make_one

    policy = load(str(td3), short_env)
    (tds,) = monitor.td_episodes(policy, short_env, 1, 7, 0.9)
    env = make_one(short_env)  # the same episode by hand: δ_t = r_t + γ Q(s', π(s')) - Q(s, a_t)
    s, _ = env.reset(seed=7)
    want = []
    while True:
        a = policy.act(s[None])
        s2, r, term, trunc, _ = env.step(a[0].astype(np.float32))
        if trunc and not term:
            break  # cut by the time limit: no next observation the policy sees, no TD error
        import torch

        with torch.no_grad():
            q = lambda x, u: float(policy.critic(torch.as_tensor(x[None], dtype=torch.float32), torch.as_tensor(u, dtype=torch.float32)))  # noqa: E731
            want.append(r + (0.0 if term else 0.9 * q(s2, policy.act(s2[None]))) - q(s, a))
        if term:
            break
        s = s2
    assert len(tds) == len(want) == 19 and np.allclose(tds, want, rtol=0, atol=1e-4)
    out = tmp_path / "mon"
    assert main(["monitor", "--policy", str(td3), "--env", short_env, "--attack", "random:0.5", "--episodes", "4",
                 "--calibration", "9", "--clean-test", "6", "--false-alarm", "0.1", "--threshold-rule", "conformal", "--window", "10", "--out", str(out)]) == 0  # fmt: skip
    doc = json.loads((out / "monitor.json").read_text())
    assert set(doc["detectors"]) == {"td_w1", "td_cusum"} and doc["gamma"] == 0.99
    from agents.obs_attacks import RandomNoise
    from certify.stats.wasserstein import w1

    ref = np.concatenate(monitor.td_episodes(policy, short_env, 4, 0, 0.99))
    att = np.concatenate(monitor.td_episodes(policy, short_env, 4, 300_000, 0.99, RandomNoise(0.5)))
    assert doc["delta_A"]["value"] == pytest.approx(w1(att, ref), rel=1e-12) and "exact" in doc["delta_A"]["guarantee"]
    for d in doc["detectors"].values():
        assert d["threshold"]["k"] == 9 and "conformal" in d["threshold"]["guarantee"]  # k = ceil(10 * 0.9)
        assert d["attack_active_episodes"] == 4 and d["clean_test_episodes"] == 6
