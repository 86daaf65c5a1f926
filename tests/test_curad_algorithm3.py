"""Algorithm 3's structure, each property a test that turns red when the structure is broken:
the run's first N_explore episodes act uniformly at random, updates interleave with the rollout,
one D_adv persists across stages and is sampled across them, β_k and the per-stage clean return
and action statistics are logged, and the default source is the SGLD-trained mixed-Nash expert."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from curad_helpers import tiny

from agents.checkpoint import load_policy
from agents.curad import CurAd

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def models():
    return load_policy(ROOT / "policies" / "ar_alpha0.1"), load_policy(ROOT / "policies" / "ddpg")


def constant_agent(runner: CurAd, value: float = 0.25) -> None:
    """The learner acts 0.25 on every output: an action that is not 0.25 came from exploration."""
    runner.learner.act = lambda obs, explore: np.full((obs.shape[0], 3), value)


def test_the_first_n_explore_episodes_take_uniform_random_actions(tmp_path, models):
    runner = CurAd(*models, tiny(explore_episodes=4, eps_max=2.0, update_every=10_000), tmp_path)  # no updates
    constant_agent(runner)
    runner.run(progress=False)
    buf = runner.buffer
    act = buf.act[: buf.size]
    random_rows = ~np.isclose(act, 0.25).all(axis=1)
    # the 4 rows' first episodes (one per env) are random, and they come first in D_adv
    assert random_rows[:4].all() and random_rows.sum() >= 4
    first_policy = int(np.argmin(random_rows))
    assert not random_rows[first_policy:].any() or runner.stage_log[0]["random_action_steps"] == random_rows.sum()
    assert np.abs(act[random_rows]).max() <= 1.0 and act[random_rows].std() > 0.3  # U(-1, 1) spread
    assert runner.stage_log[0]["random_action_steps"] == int(random_rows.sum())

    none = CurAd(*models, tiny(explore_episodes=0, eps_max=2.0, update_every=10_000), tmp_path / "none")
    constant_agent(none)
    none.run(progress=False)
    assert np.isclose(none.buffer.act[: none.buffer.size], 0.25).all()


def test_updates_interleave_with_the_rollout(tmp_path, models, monkeypatch):
    runner = CurAd(*models, tiny(), tmp_path)
    sizes: list[int] = []
    start = runner.learner.round_start
    monkeypatch.setattr(runner.learner, "round_start", lambda: sizes.append(runner.buffer.size) or start())
    runner.run(progress=False)
    per_stage = 96  # env steps per stage (the buffer holds at most that many per stage)
    assert len(sizes) >= 4
    assert sizes == sorted(sizes) and len(set(sizes)) == len(sizes)  # rounds at growing D_adv sizes
    within_first = [s for s in sizes if s <= per_stage]
    assert len(within_first) >= 2  # several rounds inside the first stage: not collect-then-update
    assert runner.stage_log[0]["update_rounds"] >= 2


def test_one_d_adv_persists_across_stages_and_is_sampled_across_them(tmp_path, models, monkeypatch):
    runner = CurAd(*models, tiny(), tmp_path)
    seen: list[tuple[int, np.ndarray]] = []
    take = runner.buffer.take

    def record(idx):
        out = take(idx)
        seen.append((len(runner.stage_log) + 1, out["stage"].copy()))
        return out

    monkeypatch.setattr(runner.buffer, "take", record)
    runner.run(progress=False)
    labels = runner.buffer.stage[: runner.buffer.size]
    assert set(np.unique(labels)) == {1.0, 2.0}
    n1 = int((labels == 1).sum())
    assert runner.stage_log[1]["buffer_size"] == runner.buffer.size and runner.buffer.size > n1
    # stage 2's minibatches draw stage-1 transitions too
    drawn_in_stage_2 = np.concatenate([lab for st, lab in seen if st == 2])
    assert (drawn_in_stage_2 == 1).any() and (drawn_in_stage_2 == 2).any()


def test_each_stage_logs_beta_clean_return_and_action_statistics(tmp_path, models):
    runner = CurAd(*models, tiny(), tmp_path)
    log = runner.run(progress=False)
    for e in log:
        assert e["beta"] >= 0
        pol = e["policy"]
        assert np.isfinite(pol["clean_return"]) and pol["verdict"] in ("constant", "saturated", "varies")
        assert len(pol["spread"]["range_frac"]) == 3 and 0 <= pol["spread"]["all_at_bound_frac"] <= 1
    import json

    saved = json.loads((tmp_path / "stage_log.json").read_text())
    assert saved["data_flow"] == "online" and saved["stopping_rule"]["threshold"] == 0.0


def test_the_stopping_rule_ends_the_curriculum_at_the_first_stage_below_the_threshold(tmp_path, models):
    log = CurAd(*models, tiny(eps_max=5.0, stop_threshold=1e9), tmp_path).run(progress=False)
    assert len(log) == 1 and log[0]["stopped"]


def test_the_default_source_is_the_sgld_trained_mixed_nash_expert():
    from certify.user_input import shipped_expert

    meta = load_policy(shipped_expert()).meta
    assert meta["algorithm"] == "ar" and meta["variant"] == "mne" and meta["alpha"] == 0.1
    assert meta["algo_config"]["sgld_psi"] > 0
    curad = load_policy(ROOT / "policies" / "curad").meta
    assert curad["source_variant"] == "mne" and curad["data_flow"] == "online"


@pytest.mark.slow
def test_a_multi_seed_curriculum_adapts_seed_s_of_its_source_and_resumes_to_the_uninterrupted_result(tmp_path):
    """curad --seeds with --from a multi-seed folder: seed s adapts that folder's seed s; a run
    stopped after seed 0 and rerun for 0,1 gives the bytes of one run for 0,1, and of a single
    --seed 1 run from seed_1."""
    import hashlib
    import shutil
    import subprocess
    import sys

    for s, name in ((0, "ar_alpha0.1"), (1, "mne_alpha0.1")):
        shutil.copytree(ROOT / "policies" / name, tmp_path / "src" / f"seed_{s}")

    def cli(*args):
        r = subprocess.run([sys.executable, "-m", "certify", "train", "curad", "--preset", "smoke", *args],
                           capture_output=True, text=True, cwd=tmp_path, timeout=600)  # fmt: skip
        assert r.returncode == 0, r.stderr
        return r

    def sha(p):
        return hashlib.sha256((tmp_path / p / "policy.safetensors").read_bytes()).hexdigest()

    cli("--from", "src", "--seeds", "0,1", "--out", "whole")
    cli("--from", "src", "--seeds", "0", "--out", "cut")
    again = cli("--from", "src", "--seeds", "0,1", "--out", "cut")
    assert "1 finished already" in again.stdout
    cli("--from", "src/seed_1", "--seed", "1", "--out", "single", "--quiet")
    assert sha("whole/seed_0") == sha("cut/seed_0") and sha("whole/seed_1") == sha("cut/seed_1") == sha("single")
    import json

    assert json.loads((tmp_path / "whole" / "seed_1" / "policy.json").read_text())["source_variant"] == "mne"
    assert json.loads((tmp_path / "whole" / "seed_0" / "policy.json").read_text())["source_variant"] == "nr"


@pytest.mark.slow
def test_a_finished_curriculum_resumed_to_a_larger_eps_max_equals_one_run_to_it(tmp_path, models):
    """The ε_max ablation continues a finished run: its stages are a prefix of the longer run's, so
    resuming with a larger ε_max gives the uninterrupted run's bytes and stage log; a smaller ε_max,
    or a larger one with anything else changed, is refused."""
    import json

    from agents.checkpoint import CheckpointError

    short, long_ = tiny(eps_max=2.0), tiny(eps_max=3.0)
    CurAd(*models, long_, tmp_path / "whole").run(progress=False)
    CurAd(*models, short, tmp_path / "cut").run(progress=False)
    log = CurAd(*models, long_, tmp_path / "cut").run(progress=False, resume=True)
    assert [e["eps"] for e in log] == [2.0, 3.0]
    for name in ("policy.safetensors", "stage_01.safetensors", "stage_02.safetensors"):  # stage 1: the short run's
        assert (tmp_path / "cut" / name).read_bytes() == (tmp_path / "whole" / name).read_bytes()
    whole = json.loads((tmp_path / "whole" / "stage_log.json").read_text())
    cut = json.loads((tmp_path / "cut" / "stage_log.json").read_text())
    drop = ("wall_s",)
    assert [{k: v for k, v in e.items() if k not in drop} for e in cut["stages"]] == \
        [{k: v for k, v in e.items() if k not in drop} for e in whole["stages"]]  # fmt: skip
    assert cut["extended_from_eps_max"] == [2.0] and whole["extended_from_eps_max"] == []
    with pytest.raises(CheckpointError, match="another config"):
        CurAd(*models, short, tmp_path / "cut").run(progress=False, resume=True)
    with pytest.raises(CheckpointError, match="another config"):
        CurAd(*models, tiny(eps_max=4.0, deps=0.5), tmp_path / "cut").run(progress=False, resume=True)
