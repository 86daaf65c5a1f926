"""Seeing vs blind vs the best fixed action: the verdict's rule, the fixed action's search and its
checkpoint (it flies exactly the action searched), the recorded-seed path, and `certify sweep
--merge`, which folds a baseline into an earlier sweep without moving any other method's numbers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.fixed_action import (
    FixedActionSearch,
    constant_actor,
    fixed_action_returns,
    flown_action,
    save_fixed_policy,  # fmt: skip
    search_fixed_action,
)
from agents.observation_use import AS_WELL, BETTER, USE_MARGIN, USES, from_recorded, use_block, use_verdict
from envs import EnvConfig

ROOT = Path(__file__).resolve().parents[1]
SHORT = EnvConfig(max_steps=60)  # short episodes: the properties hold at any horizon


def test_a_margin_beyond_two_errors_and_five_percent_is_use_of_the_observation():
    assert use_verdict(-40.0, -50.0, -48.0, sem=1.0) == (USES, "fixed")
    assert use_verdict(-40.0, -45.0, -48.0, sem=1.0) == (USES, "blind")
    # beyond 2 errors but inside 5% of the clean return: not use
    assert use_verdict(-100.0, -104.0, -110.0, sem=0.1)[0] == AS_WELL
    # beyond 5% but inside 2 errors: not use
    assert use_verdict(-40.0, -43.0, -50.0, sem=2.0)[0] == AS_WELL


def test_an_alternative_beyond_two_errors_means_it_flies_better_without_its_observation():
    assert use_verdict(-90.0, -70.0, -48.0, sem=3.0) == (BETTER, "fixed")
    assert use_verdict(-50.0, -49.0, -60.0, sem=1.0)[0] == AS_WELL  # 1 above, within 2 errors


def test_with_no_recorded_error_the_margin_alone_decides_both_ways():
    clean = -48.0
    tol = USE_MARGIN * abs(clean)
    assert use_verdict(clean, clean - 1.01 * tol, -90.0, sem=None)[0] == USES
    assert use_verdict(clean, clean - 0.5 * tol, -90.0, sem=None)[0] == AS_WELL
    assert use_verdict(clean, clean + 0.5 * tol, -90.0, sem=None)[0] == AS_WELL  # a hair better: not called better
    assert use_verdict(clean, clean + 1.01 * tol, -90.0, sem=None)[0] == BETTER


def test_a_policy_identical_to_the_fixed_action_has_zero_margin():
    r = np.array([-40.0, -45.0, -50.0, -55.0])
    u = use_block(r, r - 5.0, r.copy(), [0.0, 0.0, 0.0])
    assert u["margin"] == 0.0 and u["margin_sem"] == 0.0 and u["verdict"] == AS_WELL and u["against"] == "fixed"


def test_the_same_action_on_the_same_episodes_gives_the_same_returns_in_any_row():
    a = np.array([[0.2, -0.5, 0.1], [0.9, 0.3, -0.7], [0.2, -0.5, 0.1]])
    r = fixed_action_returns(a, SHORT, episodes=5, seed=11)
    assert r.shape == (3, 5)
    assert np.array_equal(r[0], r[2])  # common random numbers: row (c, e) is reset with seed + e
    alone = fixed_action_returns(a[1:2], SHORT, episodes=5, seed=11)
    assert np.array_equal(alone[0], r[1])
    assert not np.array_equal(r[0], r[1])


def test_the_search_is_no_worse_than_any_point_of_its_grid_on_its_own_episodes():
    import itertools

    s = FixedActionSearch(episodes=4, iterations=2, population=8, elites=3)
    found = search_fixed_action(SHORT, seed=3, search=s)
    grid = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=3)))
    best_grid = fixed_action_returns(grid, SHORT, 4, 3).mean(axis=1).max()
    assert found["search_return"] >= best_grid
    assert found["evaluated"] == 27 + 2 * 8
    again = fixed_action_returns(np.array([found["action"]]), SHORT, 4, 3).mean()
    assert again == pytest.approx(found["search_return"], abs=1e-12)


@pytest.mark.parametrize("action", [[-1.0, 1.0, 0.0], [0.37, -0.81, 0.999], [1.0, -1.0, -1.0]])
def test_the_constant_checkpoint_flies_exactly_the_action_it_names(tmp_path, action):
    import torch

    from agents.checkpoint import load_policy
    from agents.networks import NumpyPolicy

    a = flown_action(action, SHORT.obs_dim)
    assert np.allclose(a, action, atol=1e-6)
    assert all(a[i] == action[i] for i in range(3) if abs(action[i]) == 1.0)  # the bounds exactly
    save_fixed_policy(tmp_path / "fx", action, SHORT, seed=0, command="test", search={})
    b = load_policy(tmp_path / "fx")
    assert b.meta["algorithm"] == "fixed" and b.meta["fixed_action"] == a.tolist()
    obs = torch.randn(16, SHORT.obs_dim).numpy() * 50.0
    out = NumpyPolicy(b.actor)(obs)
    assert np.array_equal(out, np.tile(a, (16, 1)))
    assert torch.equal(constant_actor(action, SHORT.obs_dim)(torch.as_tensor(obs, dtype=torch.float32)),
                       torch.as_tensor(np.tile(a, (16, 1)), dtype=torch.float32))  # fmt: skip


def test_a_recorded_seed_gets_the_verdict_the_live_check_gives():
    """From a diagnose() record (means only) the verdict matches the live one where the margin is
    clear of the thresholds; the fixed action is flown on the very same episodes."""
    from agents.action_spread import diagnose

    mean, std = np.zeros(SHORT.obs_dim), np.ones(SHORT.obs_dim)
    fixed = [-1.0, 1.0, 0.0]

    def worse(obs):  # a policy with a poor constant action: the fixed one beats it by far
        return np.tile([1.0, -1.0, 1.0], (obs.shape[0], 1))

    live = diagnose(worse, SHORT, mean, std, episodes=6, seed=7, fixed_action=fixed)
    rec = from_recorded({k: live[k] for k in ("episodes", "seed", "clean_return", "noise_observation_return",
                                              "observation_value_sem", "verdict")}, SHORT, fixed)  # fmt: skip
    assert rec["fixed_return"] == live["use"]["fixed_return"]
    assert rec["verdict"] == live["use"]["verdict"] == BETTER


def _groups(methods: dict[str, list[float]], tasks) -> dict:
    out = {}
    for m, per_seed in methods.items():
        for s, base in enumerate(per_seed):
            for i, (t, n) in enumerate(tasks):
                v = base - 3.0 * i + 0.1 * s
                out[f"{m}#{s}|{t}|{n}"] = {"method": f"{m}#{s}", "threat": t, "density": n, "episodes": 10,
                                           "reward": {"mean": v}, "success": {"mean": 0.5},
                                           "conflict_steps": {"mean": 1.0}}  # fmt: skip
    return out


def test_merging_a_baseline_leaves_every_other_method_bit_identical(tmp_path):
    from certify.cli.sweep import merge_groups
    from certify.runner.seed_runs import across_seeds
    from certify.user_input import UserError

    tasks = [("none", 1), ("fixed:1", 1), ("dynamic", 4)]
    old = _groups({"DDPG": [-50.0, -51.0, -49.0], "SA": [-47.0, -46.0, -48.0, -47.5]}, tasks)
    before = across_seeds(old, reps=200)
    path = tmp_path / "summary.json"
    path.write_text(json.dumps({"jobs": 21, "groups": old, "across_seeds": before}))
    new = _groups({"Fixed": [-48.0, -48.2]}, tasks)
    got = merge_groups(path, new)
    assert got["methods"] == ["DDPG", "SA"] and got["jobs"] == 21
    after = across_seeds({**got["groups"], **new}, reps=200)
    for m in ("DDPG", "SA"):
        assert after["methods"][m] == before["methods"][m]
    assert "poi_over_reference" in after["methods"]["Fixed"]
    with pytest.raises(UserError, match="in both"):
        merge_groups(path, _groups({"SA": [-1.0, -2.0]}, tasks))
    with pytest.raises(UserError, match="tasks"):
        merge_groups(path, _groups({"Fixed": [-1.0, -2.0]}, tasks[:2]))
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(UserError, match="not a sweep summary"):
        merge_groups(tmp_path / "bad.json", new)


def test_the_diagnose_command_refuses_a_recorded_file_it_cannot_read(tmp_path):
    from certify.cli.diagnose import _read_recorded
    from certify.user_input import UserError

    bad = tmp_path / "seeds.json"
    bad.write_text('{"seeds": 3}')
    ddpg = {"DDPG": str(ROOT / "policies" / "ddpg")}
    with pytest.raises(UserError, match="not a training-seeds summary"):
        _read_recorded([("DDPG", str(bad))], ddpg)
    bad.write_text('{"seeds": {"1": {"action_diagnostics": {"clean_return": "high", "episodes": 2, "seed": 1}}}}')
    with pytest.raises(UserError, match="clean_return must be a number"):
        _read_recorded([("DDPG", str(bad))], ddpg)
    with pytest.raises(UserError, match="name the method's policy too"):
        _read_recorded([("DDPG", str(bad))], {})
    r = subprocess.run([sys.executable, "-m", "certify", "diagnose", "--methods", "DDPG", "--recorded", f"DDPG={bad}"],
                       capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "not a training-seeds summary" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_write_fixed_refuses_a_folder_it_did_not_write_and_writes_nothing(tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    r = subprocess.run([sys.executable, "-m", "certify", "diagnose", "--methods", "none", "--write-fixed", str(mine)],
                       capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"] and (mine / "notes.txt").read_text() == "keep me"


def test_a_threat_on_the_victims_q_does_not_apply_to_an_actor_only_policy_and_is_refused_by_name():
    from agents.checkpoint import load_policy
    from certify.attacks.threats import applicable_threats

    fixed = load_policy(ROOT / "policies" / "fixed_action" / "seed_0")
    usable, skipped = applicable_threats(fixed, ["fixed", "critic", "mad", "dynamic"])
    assert usable == ["fixed", "mad", "dynamic"] and list(skipped) == ["critic"] and "Q-function" in skipped["critic"]
    assert applicable_threats(load_policy(ROOT / "policies" / "ddpg"), ["critic", "fixed"]) == (["critic", "fixed"], {})
    r = subprocess.run([sys.executable, "-m", "certify", "attack", "--policy", str(ROOT / "policies" / "fixed_action" / "seed_0"),
                        "--threats", "critic", "--out", "o_never"], capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode == 2 and "Traceback" not in r.stderr and "actor only" in r.stderr
    assert not (ROOT / "o_never").exists()
