"""The action-spread diagnostic tells a constant or saturated controller from one that uses its
observation, on hand-made action sets and on real policies flown in the env."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.action_spread import CONSTANT_SPREAD, action_spread, diagnose, verdict
from envs import EnvConfig


def test_a_constant_action_set_is_called_constant():
    a = np.full((200, 3), 0.3) + 1e-4 * np.random.default_rng(0).standard_normal((200, 3))
    s = action_spread(a)
    assert max(s["range_frac"]) < CONSTANT_SPREAD and verdict(s) == "constant"


def test_actions_at_a_corner_of_the_box_are_called_saturated():
    rng = np.random.default_rng(1)
    a = np.sign(rng.standard_normal((500, 3)))  # bang-bang: every output at ±1
    a[:20] = rng.uniform(-0.5, 0.5, (20, 3))  # 4% of the states inside the box
    s = action_spread(a)
    assert abs(s["all_at_bound_frac"] - 0.96) < 1e-12 and verdict(s) == "saturated"


def test_actions_spread_over_the_box_are_called_varying():
    a = np.random.default_rng(2).uniform(-1, 1, (500, 3))
    s = action_spread(a)
    assert min(s["range_frac"]) > 0.8 and s["all_at_bound_frac"] == 0.0 and verdict(s) == "varies"
    # the quantile range matches numpy's per output (reference)
    q = np.quantile(a, [0.05, 0.95], axis=0)
    assert np.allclose(s["range_frac"], (q[1] - q[0]) / 2)


def test_a_constant_policy_in_the_env_is_flagged_and_gains_nothing_from_its_observation():
    cfg = EnvConfig()
    mean, std = np.zeros(cfg.obs_dim), np.ones(cfg.obs_dim)

    def constant(obs):
        return np.full((obs.shape[0], 3), 0.2)

    d = diagnose(constant, cfg, mean, std, episodes=4, seed=5)
    assert d["verdict"] == "constant"
    assert d["observation_value"] == 0.0  # same seeds, same actions: the same episodes


def test_a_policy_that_reads_its_observation_varies_and_loses_return_without_it():
    from pathlib import Path

    from agents.action_spread import diagnose_bundle
    from agents.checkpoint import load_policy

    b = load_policy(Path(__file__).resolve().parents[1] / "policies" / "ddpg")
    with torch.no_grad():
        d = diagnose_bundle(b, episodes=6, seed=5)
    assert d["verdict"] == "varies" and max(d["spread"]["range_frac"]) > 0.5
    assert d["observation_value"] > 0  # seeing the state is worth return


@pytest.mark.slow  # about 12 CPU-s: the command end to end; tests/test_observation_use.py keeps fast diagnose tests
def test_the_diagnose_command_flags_a_constant_controller_beside_a_varying_one(tmp_path):
    """A copy of the shipped DDPG whose last layer is zeroed (its action a constant tanh(bias)) is
    flagged constant; the DDPG and the shipped Meta-adv (retrained: it varies) are not."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    from checkpoint_helpers import resave, tensors_of

    root = Path(__file__).resolve().parents[1]
    const = tmp_path / "const"
    shutil.copytree(root / "policies" / "ddpg", const)
    t = tensors_of(const / "policy")
    t["actor.body.4.weight"] = torch.zeros_like(t["actor.body.4.weight"])
    t["actor.body.4.bias"] = torch.full_like(t["actor.body.4.bias"], 0.3)
    resave(const / "policy", t)
    out = tmp_path / "diag.md"
    r = subprocess.run([sys.executable, "-m", "certify", "diagnose", "--methods", "DDPG,Meta-adv", "--policies",
                        f"Const={const}", "--episodes", "20", "--results", str(out)],
                       capture_output=True, text=True, cwd=root)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = {line.split()[0]: line for line in r.stdout.splitlines()[1:4]}
    assert rows["DDPG"].split()[1] == "varies" and rows["Meta-adv"].split()[1] == "varies"
    assert rows["Const"].split()[1] == "constant"
    const_rows = [line for line in out.read_text().splitlines() if line.startswith("| Const |")]
    assert len(const_rows) == 1 and const_rows[0].rstrip().endswith("| constant |")
    assert "uses its observation" not in const_rows[0]  # a constant controller never uses what it sees
