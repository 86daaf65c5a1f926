"""The sweep store reads back only what it wrote: a planted link is never followed, a damaged or
edited database is refused in one line naming the job (never served short or altered), SQLite's
own failures are sorted into the operating system's (exit 1) and a damaged file's (exit 2), and
a grid or a command line that names one job twice is refused."""

from __future__ import annotations

import errno
import json
import os
import sqlite3
from pathlib import Path

import pytest

from certify.cli.main import main
from certify.runner.sweep import EvalJob, SweepStore, grid
from certify.runner.sweep_store import DB, LOCK, MANIFEST, METRICS, sqlite_failure
from common.outputs import OutputError

ROOT = Path(__file__).resolve().parents[1]
DDPG = str(ROOT / "policies" / "ddpg")


def _jobs():
    return grid({"DDPG": DDPG}, ["none", "fixed:1"], [1], [0], 8, 4, True)


def _result(job: EvalJob) -> dict:
    """A job's result without flying it (the store checks shapes and values, not physics)."""
    return {m: [float(job.first_seed + i) / 10 for i in range(job.episodes)] for m in METRICS}


def _filled(folder: Path) -> list[EvalJob]:
    jobs = _jobs()
    store = SweepStore(folder, jobs)
    for j in jobs:
        store.put(j, _result(j), 0.1)
    store.close()
    return jobs


def test_a_planted_lock_link_is_never_followed_nor_its_target_created(tmp_path):
    store = tmp_path / "s"
    _filled(store)
    target = tmp_path / "elsewhere" / "X"
    target.parent.mkdir()
    os.unlink(store / LOCK)
    os.symlink(target, store / LOCK)
    with pytest.raises(OutputError, match="symbolic link"):
        SweepStore(store, _jobs())
    assert not os.path.lexists(target)


def test_a_training_runs_planted_lock_link_is_never_followed(tmp_path):
    from common.outputs import RUN_LOCK, RUN_MARKER
    from common.run_dir import RunDir

    run = tmp_path / "run"
    run.mkdir()
    (run / RUN_MARKER).write_text(json.dumps({"format": "certify-rl/run", "algorithm": "ddpg"}))
    target = tmp_path / "X"
    os.symlink(target, run / RUN_LOCK)
    with pytest.raises(OutputError, match="symbolic link"), RunDir(run, "ddpg", resume=True):
        pass
    assert not os.path.lexists(target)


def test_a_store_with_missing_episode_rows_is_refused_naming_the_job(tmp_path):
    jobs = _filled(tmp_path / "s")
    with sqlite3.connect(tmp_path / "s" / DB) as c:
        c.execute("DELETE FROM episodes WHERE key = ? AND episode = 2", (jobs[1].key(),))
    with pytest.raises(OutputError, match=f"job {jobs[1].key()} .* has 3 of its 4 episode rows"):
        SweepStore(tmp_path / "s", jobs)


@pytest.mark.parametrize("sql, what", [
    ("UPDATE episodes SET reward = NULL WHERE episode = 1", "not a finite number"),
    ("UPDATE episodes SET reward = 'high' WHERE episode = 1", "not a finite number"),
    ("UPDATE episodes SET reward = 9e999 WHERE episode = 1", "not a finite number"),
    ("UPDATE episodes SET seed = seed + 1 WHERE episode = 0", "seed"),
    ("UPDATE episodes SET episode = 7 WHERE episode = 3", "episode rows"),
    ("DROP TABLE episodes", "columns"),
    ("ALTER TABLE episodes RENAME COLUMN reward TO prize", "columns"),
])  # fmt: skip
def test_damaged_store_contents_are_refused_in_one_line(tmp_path, sql, what):
    jobs = _filled(tmp_path / "s")
    with sqlite3.connect(tmp_path / "s" / DB) as c:
        c.execute(sql)
    if sql.startswith("DROP"):  # the store recreates a dropped table empty: then a held job has no rows
        what = "episode rows"
    with pytest.raises(OutputError, match=what) as e:
        SweepStore(tmp_path / "s", jobs)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("keys", [[1, 2, {}], ["not-a-key"], "abc", None])
def test_a_manifest_whose_keys_are_not_job_keys_is_refused(tmp_path, keys):
    jobs = _filled(tmp_path / "s")
    doc = json.loads((tmp_path / "s" / MANIFEST).read_text())
    doc["keys"] = keys
    (tmp_path / "s" / MANIFEST).write_text(json.dumps(doc))
    with pytest.raises(OutputError, match="not a sweep manifest"):
        SweepStore(tmp_path / "s", jobs)


def test_the_cli_refuses_a_store_with_a_missing_row_and_exits_2(tmp_path, capsys):
    argv = ["sweep", "--policies", f"DDPG={DDPG}", "--threats", "none", "--densities", "1", "--episodes", "4",
            "--block", "2", "--jobs", "1", "--store", str(tmp_path / "s")]  # fmt: skip
    assert main(argv) == 0
    with sqlite3.connect(tmp_path / "s" / DB) as c:
        c.execute("DELETE FROM episodes WHERE rowid = (SELECT MIN(rowid) FROM episodes)")
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("certify: error:") and "episode rows" in err and err.count("\n") == 1


@pytest.mark.parametrize("code, errno_, kind", [(13, errno.ENOSPC, OSError), (10, errno.EIO, OSError),
                                                 (8, errno.EROFS, OSError), (11, None, OutputError),
                                                 (26, None, OutputError)])  # fmt: skip
def test_sqlite_failures_are_the_systems_or_the_files(tmp_path, code, errno_, kind):
    e = sqlite3.OperationalError("database or disk is full")
    e.sqlite_errorcode = code
    got = sqlite_failure(e, tmp_path / DB)
    assert type(got) is kind
    if errno_ is not None:
        assert got.errno == errno_ and got.filename == str(tmp_path / DB)


def test_a_full_disk_while_a_job_is_written_is_an_os_error(tmp_path, monkeypatch):
    jobs = _jobs()
    store = SweepStore(tmp_path / "s", jobs)

    class FullDisk:
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def execute(self, *a):
            e = sqlite3.OperationalError("database or disk is full")
            e.sqlite_errorcode = 13
            raise e

    real = store.db
    store.db = FullDisk()
    with pytest.raises(OSError) as e:
        store.put(jobs[0], _result(jobs[0]), 0.1)
    assert e.value.errno == errno.ENOSPC
    store.db = real
    store.close()


@pytest.mark.parametrize("argv, message", [
    (["sweep", "--threats", "fixed:1,fixed:1.0"], "name the same threat"),
    (["sweep", "--threats", "none,clean"], "name the same threat"),
    (["report", "--attacks", "pgd:1,transfer:1.0"], "name the same threat"),
    (["report", "--attacks", "fixed:1,fixed:1.0"], "name the same threat"),
    (["sweep", "--methods", "Bogus"], "unknown method"),
    (["sweep", "--methods", "DDPG", "--policies", "DDPG=policies/curad"], "named by --methods"),
    (["compare", "--methods", "DDPG", "--policies", "DDPG=policies/curad"], "named by --methods"),
    (["compare", "--methods", "DDPG,DDPG"], "twice"),
    (["train", "ddpg", "--seeds", "0,1", "--seed", "3"], "--seed applies with a single run"),
    (["sweep", "--methods", "DDPG", "--backend", "ray", "--address", ""], "must name an address"),
    (["sweep", "--methods", "DDPG", "--backend", "ray", "--address", " "], "must name an address"),
])  # fmt: skip
def test_a_job_or_option_given_twice_or_moot_is_refused_in_one_line(tmp_path, capsys, argv, message):
    out = ["--store", str(tmp_path / "s")] if argv[0] == "sweep" else ["--out", str(tmp_path / "o")]
    assert main([*argv, *out]) == 2
    err = capsys.readouterr().err
    assert err.startswith("certify: error:") and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "s").exists() and not (tmp_path / "o").exists()


def test_a_grid_never_names_one_job_twice():
    with pytest.raises(ValueError, match="one job twice"):
        grid({"DDPG": DDPG}, ["none", "none"], [1], [0], 4, 4, True)
