"""The sweep runner: backends agree with the serial run, a killed sweep resumes running only the
missing jobs, the store refuses another sweep's folder, and the numbers do not depend on blocks."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from certify.runner.sweep import EvalJob, MemoryStore, SweepStore, grid, run_job, run_sweep
from common.outputs import OutputError

ROOT = Path(__file__).resolve().parents[1]
DDPG = str(ROOT / "policies" / "ddpg")
CURAD = str(ROOT / "policies" / "curad")


def _jobs(episodes=8, block=4):
    return grid({"DDPG": DDPG, "CurAd": CURAD}, ["none", "fixed:1", "dynamic"], [1, 3], [0, 7], episodes, block, True)


@pytest.mark.slow
def test_local_pool_equals_serial_and_blocks_do_not_change_the_numbers():
    jobs = _jobs()
    serial = run_sweep(jobs, MemoryStore(), workers=1, progress=False)
    pooled = run_sweep(jobs, MemoryStore(), workers=2, progress=False)
    assert serial == pooled
    # one block of 8 equals two blocks of 4, episode for episode, up to float32 rounding: the actor's
    # matrix products round differently at another batch size, which is why the block is in the key
    whole = run_job(EvalJob(DDPG, "DDPG", "dynamic", 3, 7, 0, 8, True))
    parts = [r for j, r in zip(jobs, serial, strict=True) if (j.method, j.threat, j.density, j.seed) ==
             ("DDPG", "dynamic", 3, 7)]  # fmt: skip
    assert len(parts) == 2
    for k in whole:
        np.testing.assert_allclose(whole[k], parts[0][k] + parts[1][k], rtol=1e-4, atol=1e-6)


def test_a_job_key_names_every_field_of_its_spec():
    a = EvalJob(DDPG, "DDPG", "none", 1, 0, 0, 4, True)
    variants = [EvalJob(CURAD, "DDPG", "none", 1, 0, 0, 4, True), EvalJob(DDPG, "x", "none", 1, 0, 0, 4, True),
                EvalJob(DDPG, "DDPG", "dynamic", 1, 0, 0, 4, True), EvalJob(DDPG, "DDPG", "none", 2, 0, 0, 4, True),
                EvalJob(DDPG, "DDPG", "none", 1, 1, 0, 4, True), EvalJob(DDPG, "DDPG", "none", 1, 0, 1, 4, True),
                EvalJob(DDPG, "DDPG", "none", 1, 0, 0, 5, True), EvalJob(DDPG, "DDPG", "none", 1, 0, 0, 4, False)]  # fmt: skip
    assert len({a.key(), *(v.key() for v in variants)}) == 1 + len(variants)


def test_the_store_refuses_a_different_sweep_and_a_users_folder(tmp_path):
    jobs = _jobs()
    SweepStore(tmp_path / "s", jobs).close()
    with pytest.raises(OutputError, match="different sweep"):
        SweepStore(tmp_path / "s", jobs[:-1])
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    with pytest.raises(OutputError):
        SweepStore(user, jobs)
    assert (user / "notes.txt").read_text() == "mine"


_UNCOMMITTED_JOB = """
import os, sqlite3, sys
c = sqlite3.connect(sys.argv[1], isolation_level=None)
c.execute("BEGIN IMMEDIATE")
c.execute("INSERT INTO jobs VALUES ('half-written', '{}', 0)")
c.execute("PRAGMA cache_spill=1")
os._exit(0)  # killed mid-transaction: SQLite's hot journal stays beside the database
"""


def test_a_store_killed_mid_write_reopens_without_the_half_written_job(tmp_path):
    jobs = _jobs()
    store = SweepStore(tmp_path / "s", jobs)
    store.put(jobs[0], run_job(jobs[0]), 1.0)
    store.close()
    subprocess.run([sys.executable, "-c", _UNCOMMITTED_JOB, str(tmp_path / "s" / "results.sqlite")], check=True)
    assert (tmp_path / "s" / "results.sqlite-journal").exists()
    (tmp_path / "s" / ".manifest.json.abcd1234.tmp").write_text("{half")  # a killed atomic write
    again = SweepStore(tmp_path / "s", jobs)
    assert again.done() == {jobs[0].key()}  # rolled back: the half-written job is not counted
    assert not (tmp_path / "s" / ".manifest.json.abcd1234.tmp").exists()
    again.close()


_HOLD_STORE = """
import sys, time
sys.path.insert(0, sys.argv[1])
sys.path.insert(0, sys.argv[1] + "/tests")
from test_sweep import _jobs
from certify.runner.sweep import SweepStore
store = SweepStore(sys.argv[2], _jobs())
print("holding", flush=True)
time.sleep(600)
"""


def test_the_store_refuses_a_second_driver_and_leftovers_it_did_not_write(tmp_path):
    jobs = _jobs()
    SweepStore(tmp_path / "s", jobs).close()
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_STORE, str(ROOT), str(tmp_path / "s")], stdout=subprocess.PIPE,
                              text=True)  # fmt: skip
    assert holder.stdout.readline().strip() == "holding"
    with pytest.raises(OutputError, match="in use by another sweep"):
        SweepStore(tmp_path / "s", jobs)
    holder.kill()
    holder.wait(timeout=30)
    SweepStore(tmp_path / "s", jobs).close()  # a killed driver's lock is gone with it
    for name in ("notes.sqlite-journal", "results.sqlite-notes", ".notes.txt.abcd1234.tmp"):
        (tmp_path / "s" / name).write_text("mine")
        with pytest.raises(OutputError, match="did not write"):
            SweepStore(tmp_path / "s", jobs)
        assert (tmp_path / "s" / name).read_text() == "mine"
        (tmp_path / "s" / name).unlink()
    target = tmp_path / "precious.txt"
    target.write_text("mine")
    for name in ("results.sqlite-journal", ".manifest.json.abcd1234.tmp"):  # the leftovers' names, as links
        (tmp_path / "s" / name).symlink_to(target)
        with pytest.raises(OutputError, match="did not write"):
            SweepStore(tmp_path / "s", jobs)
        assert target.read_text() == "mine"
        (tmp_path / "s" / name).unlink()


def _sweep_cmd(store: Path) -> list[str]:
    return [sys.executable, "-m", "certify", "sweep", "--policies", f"DDPG={DDPG},CurAd={CURAD}", "--threats",
            "none,fixed:1,dynamic", "--densities", "1,2", "--seeds", "0,1", "--episodes", "12",
            "--block", "4", "--jobs", "2", "--store", str(store)]  # fmt: skip


def _done(store: Path) -> list[str]:
    db = store / "results.sqlite"
    if not db.exists():
        return []
    try:
        with sqlite3.connect(db, timeout=5) as c:
            return [k for (k,) in c.execute("SELECT key FROM jobs")]
    except sqlite3.OperationalError:  # the table does not exist yet
        return []


def _processes_naming(path, within: float) -> list[int]:
    """Pids whose command line names `path`, after waiting up to `within` seconds for them to go."""
    deadline = time.time() + within
    while True:
        pids = []
        for d in Path("/proc").iterdir():
            try:
                if d.name.isdigit() and str(path).encode() in (d / "cmdline").read_bytes():
                    pids.append(int(d.name))
            except OSError:
                continue
        if not pids or time.time() > deadline:
            return pids
        time.sleep(0.2)


@pytest.mark.slow
def test_a_sigterm_stops_a_pooled_run_at_once_and_its_workers_with_it(tmp_path):
    """`certify verify --jobs 2` over two patterns that take tens of seconds each: SIGTERM once
    the workers run must end the driver (exit 143, nothing written) and its workers within
    seconds; the pool's exit used to wait for the running jobs (63 s measured)."""
    out = tmp_path / "ver"
    proc = subprocess.Popen([sys.executable, "-m", "certify", "verify", "--patterns", "1,2", "--jobs", "2", "--quiet",
                             "--out", str(out)], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    deadline = time.time() + 60
    while len(_processes_naming(out, within=0)) < 3:  # the driver and its two workers
        assert proc.poll() is None and time.time() < deadline, proc.communicate()
        time.sleep(0.1)
    time.sleep(3)  # inside the jobs
    t = time.time()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143 and err.strip() == "certify: terminated", err
    assert time.time() - t < 20
    assert _processes_naming(out, within=5) == [] and not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == []


@pytest.mark.slow
def test_a_killed_sweep_resumes_running_only_the_missing_jobs(tmp_path):
    store = tmp_path / "sweep"
    total = 2 * 3 * 2 * 2 * 3  # methods x threats x densities x seeds x blocks
    proc = subprocess.Popen(_sweep_cmd(store), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while len(_done(store)) < 10:
        assert proc.poll() is None and time.time() < deadline, "the sweep ended before it was killed"
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert _processes_naming(store, within=10) == [], "the killed driver's workers are still running"
    before = _done(store)
    assert 10 <= len(before) < total
    r = subprocess.run(_sweep_cmd(store), cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"{total} jobs, {len(before)} already in" in r.stdout  # only the missing ones ran
    after = _done(store)
    assert len(after) == len(set(after)) == total and set(before) <= set(after)  # none lost, none twice
    with sqlite3.connect(store / "results.sqlite") as c:
        assert c.execute("SELECT COUNT(*) FROM episodes").fetchone()[0] == total * 4
    # the resumed sweep's numbers equal an uninterrupted one's
    fresh = tmp_path / "fresh"
    assert subprocess.run(_sweep_cmd(fresh), cwd=tmp_path, capture_output=True, text=True, timeout=300).returncode == 0
    a = json.loads((store / "summary.json").read_text())
    b = json.loads((fresh / "summary.json").read_text())
    assert a == b


@pytest.mark.slow
def test_ray_backend_equals_the_local_one():
    pytest.importorskip("ray", reason="the ray extra is not installed (pip install '.[ray]')")
    jobs = _jobs(episodes=4, block=4)[:6]
    local = run_sweep(jobs, MemoryStore(), workers=1, progress=False)
    on_ray = run_sweep(jobs, MemoryStore(), backend="ray", workers=2, progress=False)
    assert local == on_ray
    assert np.isfinite(np.concatenate([r["reward"] for r in on_ray])).all()


@pytest.mark.slow
def test_multi_seed_training_equals_single_runs_and_skips_finished_seeds(tmp_path):
    import hashlib

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "certify", *args], capture_output=True, text=True, cwd=tmp_path,
                              timeout=600)  # fmt: skip

    r = cli("train", "ddpg", "--preset", "smoke", "--seeds", "0,1", "--jobs", "2", "--out", "multi")
    assert r.returncode == 0, r.stderr
    one = cli("train", "ddpg", "--preset", "smoke", "--seed", "1", "--out", "single", "--quiet")
    assert one.returncode == 0, one.stderr

    def sha(p):
        return hashlib.sha256((tmp_path / p / "policy.safetensors").read_bytes()).hexdigest()

    assert sha("multi/seed_1") == sha("single") != sha("multi/seed_0")
    again = cli("train", "ddpg", "--preset", "smoke", "--seeds", "0,1", "--out", "multi")
    assert again.returncode == 0 and "2 finished already" in again.stdout and "training 0" in again.stdout
    doc = json.loads((tmp_path / "multi" / "seeds.json").read_text())
    assert set(doc["seeds"]) == {"0", "1"} and all(v["eval"]["episodes"] > 0 for v in doc["seeds"].values())


@pytest.mark.slow
@pytest.mark.parametrize("name,content", [("results.sqlite", b"not a database"), ("manifest.json", b"[[[["),
                                          ("manifest.json", b"[" * 100_000)])  # fmt: skip
def test_a_damaged_store_gets_one_line_and_nothing_is_overwritten(tmp_path, name, content):
    store = tmp_path / "s"
    args = ["sweep", "--policies", f"DDPG={DDPG}", "--threats", "none", "--densities", "1", "--episodes", "4",
            "--block", "4", "--store", str(store)]  # fmt: skip
    assert subprocess.run([sys.executable, "-m", "certify", *args], capture_output=True, timeout=120).returncode == 0
    (store / name).write_bytes(content)
    r = subprocess.run([sys.executable, "-m", "certify", *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert (store / name).read_bytes() == content


@pytest.mark.slow
def test_a_policy_saved_again_at_its_path_is_never_served_the_old_results(tmp_path):
    """The store keys each job by the policy's weights too: resuming after another policy was
    saved at the same path is refused in one line (the store's results left as they are), and
    a job whose policy file changed while the run went on stops with a one-line error."""
    import shutil

    from certify.runner.sweep import PolicyChanged

    pol, store = tmp_path / "pol", tmp_path / "s"
    shutil.copytree(DDPG, pol)
    args = ["sweep", "--policies", f"X={pol}", "--threats", "none", "--densities", "1", "--episodes", "2",
            "--block", "2", "--store", str(store)]  # fmt: skip
    assert subprocess.run([sys.executable, "-m", "certify", *args], capture_output=True, timeout=120).returncode == 0
    before = (store / "results.sqlite").read_bytes()
    shutil.rmtree(pol)
    shutil.copytree(CURAD, pol)
    r = subprocess.run([sys.executable, "-m", "certify", *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "other weights" in r.stderr, r.stderr
    assert (store / "results.sqlite").read_bytes() == before
    job = grid({"X": str(pol)}, ["none"], [1], [0], 1, 1, True, weights={"X": "0" * 64})[0]
    with pytest.raises(PolicyChanged, match="replaced while the run went on"):
        run_job(job)
    from agents.checkpoint import load_policy

    mine = load_policy(pol).meta["weights_sha256"]
    transfer = EvalJob(str(pol), "X", "transfer:1", 1, 0, 0, 1, True, DDPG, mine, "0" * 64)  # its attacker replaced
    with pytest.raises(PolicyChanged, match="transfer threat's model"):
        run_job(transfer)
    run_job(EvalJob(str(pol), "X", "transfer:1", 1, 0, 0, 1, True, DDPG, mine,
                    load_policy(DDPG).meta["weights_sha256"]))  # the planned weights: it runs


def test_a_jobs_key_names_its_policy_by_weights_not_by_path():
    """A store resumes from another checkout, and a cluster node holds the files elsewhere: a job
    with a weights digest is keyed by the digest, not the path (without one, the path keys it)."""
    a = EvalJob(DDPG, "DDPG", "none", 1, 0, 0, 4, True, weights="ab" * 32)
    moved = EvalJob("/elsewhere/ddpg", "DDPG", "none", 1, 0, 0, 4, True, weights="ab" * 32)
    other = EvalJob(DDPG, "DDPG", "none", 1, 0, 0, 4, True, weights="cd" * 32)
    assert a.key() == moved.key() != other.key()
    t1 = EvalJob(DDPG, "DDPG", "transfer:1", 1, 0, 0, 4, True, "/a/nominal", "ab" * 32, "ef" * 32)
    t2 = EvalJob(DDPG, "DDPG", "transfer:1", 1, 0, 0, 4, True, "/b/nominal", "ab" * 32, "ef" * 32)
    t3 = EvalJob(DDPG, "DDPG", "transfer:1", 1, 0, 0, 4, True, "/a/nominal", "ab" * 32, "00" * 32)
    assert t1.key() == t2.key() != t3.key()
    assert EvalJob(DDPG, "DDPG", "none", 1, 0, 0, 4, True).key() != EvalJob(CURAD, "DDPG", "none", 1, 0, 0, 4, True).key()


def test_a_shipped_job_runs_from_its_bytes_where_its_path_does_not_exist(tmp_path, monkeypatch):
    """What a Ray worker does with a job: its policy (and the transfer threat's nominal model) come
    as bytes and are written to a folder named by their digest; the job's own paths are never
    read, and the numbers equal the job run from its files."""
    import shutil

    from agents.checkpoint import load_policy
    from certify.runner import sweep

    pol = tmp_path / "pol"
    shutil.copytree(DDPG, pol)
    digest = load_policy(pol).meta["weights_sha256"]
    job = EvalJob(str(pol), "DDPG", "transfer:1", 1, 3, 0, 2, True, str(pol), digest, digest)
    files = sweep.job_files(job)
    assert set(files) == {"policy", "attacker"}
    expected = run_job(job)
    shutil.rmtree(pol)  # gone on "this node": only the shipped bytes remain
    import tempfile

    (tmp_path / "node").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "node"))
    sweep.cached_policy.cache_clear()
    got, _ = sweep._run_shipped(job, files)
    assert got == expected
    assert len(list((tmp_path / "node" / "certify-ray").iterdir())) == 1  # policy and nominal: the same bytes


@pytest.mark.slow
def test_a_sweep_runs_on_a_two_node_ray_cluster_from_another_checkout(tmp_path):
    """Two Ray nodes on this machine (a head and a worker started in another working folder), a
    driver in a third folder naming its policy by a relative path no node can resolve: the code and
    the policy's bytes travel with the jobs, the numbers equal the local backend's, and the store
    resumes from another folder holding the same policy elsewhere."""
    pytest.importorskip("ray", reason="the ray extra is not installed (pip install '.[ray]')")
    import shutil
    import socket

    ray_bin = Path(sys.executable).parent / "ray"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    head, node, driver = (tmp_path / n for n in ("head", "node", "driver"))
    for d in (head, node, driver):
        d.mkdir()
    shutil.copytree(DDPG, driver / "pol")
    env = {**__import__("os").environ, "RAY_USAGE_STATS_ENABLED": "0"}
    address = f"127.0.0.1:{port}"
    try:
        r = subprocess.run([str(ray_bin), "start", "--head", "--port", str(port), "--node-ip-address", "127.0.0.1",
                            "--num-cpus", "1", "--include-dashboard", "false", "--disable-usage-stats"],
                           cwd=head, env=env, capture_output=True, text=True, timeout=180)  # fmt: skip
        assert r.returncode == 0, r.stderr[-2000:]
        r = subprocess.run([str(ray_bin), "start", "--address", address, "--node-ip-address", "127.0.0.1",
                            "--num-cpus", "1", "--disable-usage-stats"], cwd=node, env=env, capture_output=True,
                           text=True, timeout=180)  # fmt: skip
        assert r.returncode == 0, r.stderr[-2000:]
        argv = ["sweep", "--policies", "DDPG=pol", "--threats", "none,fixed:1", "--densities", "1", "--episodes", "4",
                "--block", "2"]  # fmt: skip
        r = subprocess.run([sys.executable, "-m", "certify", *argv, "--backend", "ray", "--address", address,
                            "--store", "s"], cwd=driver, env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
        assert r.returncode == 0, r.stderr[-3000:]
    finally:
        subprocess.run([str(ray_bin), "stop", "--force"], env=env, capture_output=True, timeout=120)
    local = subprocess.run([sys.executable, "-m", "certify", *argv, "--jobs", "1", "--store", "local"], cwd=driver,
                           capture_output=True, text=True, timeout=600)  # fmt: skip
    assert local.returncode == 0, local.stderr
    on_ray = json.loads((driver / "s" / "summary.json").read_text())
    assert on_ray == json.loads((driver / "local" / "summary.json").read_text())
    # the same store, resumed from another folder where the policy lies under another name: no job reruns
    other = tmp_path / "other"
    other.mkdir()
    shutil.move(str(driver / "pol"), other / "policy-copy")
    argv[2] = "DDPG=policy-copy"
    again = subprocess.run([sys.executable, "-m", "certify", *argv, "--jobs", "1", "--store", str(driver / "s")],
                           cwd=other, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert again.returncode == 0, again.stderr
    assert "4 already in" in again.stdout


def test_a_sweep_flies_the_transfer_threat_with_the_nominal_model_and_refuses_a_learned_one(tmp_path):
    from certify.runner.sweep import check_threat

    r = subprocess.run([sys.executable, "-m", "certify", "sweep", "--policies", f"DDPG={DDPG}", "--threats",
                        "none,transfer:2", "--densities", "1", "--episodes", "2", "--block", "2", "--jobs", "1",
                        "--store", str(tmp_path / "s")], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    groups = json.loads((tmp_path / "s" / "summary.json").read_text())["groups"]
    assert {g["threat"] for g in groups.values()} == {"clean", "transfer:2"}
    with pytest.raises(ValueError, match="learned attack"):
        check_threat("adversary:1")

