"""The sweep's store: a folder (a certify output of kind "sweep") holding `manifest.json` (the
sweep's job specs, written once, atomically) and `results.sqlite` (one transaction per finished
job: its spec row and its episodes' rows; the job key is the primary key).

Only the driver writes; a killed sweep loses at most the jobs in flight. What is read back is
checked, not trusted: the tables' columns, every held job's episode count, episode numbers, seeds
and values (finite numbers), so a damaged or edited store is refused in one line naming the job,
never served as a shorter or altered result. SQLite's own failures are sorted the same way: the
operating system's (a full disk, a read-only place) surface as OSError (the CLI's exit 1), a
damaged database as OutputError (exit 2).
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import sqlite3
from collections.abc import Iterable, Sequence
from pathlib import Path

from common.atomic_io import atomic_write_json, clean_stale_tmp
from common.outputs import OUTPUT_MARKER, OutputError, check_output_dir, exclusive_lock, read_marker

KIND = "sweep"
MANIFEST, DB, LOCK = "manifest.json", "results.sqlite", ".certify-sweep.lock"
METRICS = ("reward", "success", "steps", "conflict_steps", "min_clearance_true", "min_clearance_perceived",
           "divergence")  # fmt: skip  (envs.rollout.EpisodeMetrics, in its order)
JOB_KEY = re.compile(r"^[0-9a-f]{24}$")  # EvalJob.key()
JOB_COLUMNS = ("key", "spec", "seconds")
EPISODE_COLUMNS = ("key", "episode", "seed", *METRICS)

# SQLite's primary result codes that mean the operating system refused (sqlite3.h)
_OS_CODES = {3: errno.EACCES, 5: errno.EBUSY, 6: errno.EBUSY, 8: errno.EROFS, 10: errno.EIO, 13: errno.ENOSPC,
             14: errno.ENOENT, 22: errno.EFBIG}  # fmt: skip


def sqlite_failure(e: sqlite3.Error, path: Path) -> Exception:
    """The exception to raise for SQLite's `e` on the database `path`: an OSError where the
    operating system refused (disk full, I/O, read-only, cannot open), else an OutputError saying
    the file is not a sound sweep database."""
    code = getattr(e, "sqlite_errorcode", None)
    if code is not None and (code & 0xFF) in _OS_CODES:
        return OSError(_OS_CODES[code & 0xFF], f"{e} (SQLite, writing the sweep store)", str(path))
    return OutputError(f"--store {path.parent}: {path.name} is not a sound sweep database ({' '.join(str(e).split())})")


class SweepStore:
    """The folder of one sweep (see the module docstring). `jobs` is the sweep's full job list."""

    def __init__(self, folder: str | os.PathLike, jobs: Sequence, inputs: Iterable = ()) -> None:
        self.folder = Path(folder)
        self._lock_fd: int | None = None
        self.db: sqlite3.Connection | None = None
        self._planned = {j.key(): j for j in jobs}
        check_output_dir(self.folder, KIND, inputs=inputs, flag="--store", in_place=True)
        keys = sorted(self._planned)
        manifest = self.folder / MANIFEST
        if manifest.exists():
            doc = read_manifest(manifest)
            if sorted(doc["keys"]) != keys:
                def plan(specs):  # the sweep without the weights it was planned with
                    return sorted(json.dumps({k: v for k, v in d.items() if k not in ("weights", "attacker_weights")},
                                             sort_keys=True) for d in specs)  # fmt: skip

                if isinstance(doc.get("jobs"), list) and all(isinstance(d, dict) for d in doc["jobs"]) and \
                        plan(doc["jobs"]) == plan(j.spec() for j in jobs):  # fmt: skip
                    raise OutputError(f"--store {self.folder} holds this sweep for other weights of a policy (one was "
                                      "saved again at its path since, or the store predates the weights' record); "
                                      "choose another folder: its results are not this policy's")  # fmt: skip
                raise OutputError(f"--store {self.folder} holds a different sweep ({len(doc['keys'])} jobs); "
                                  "choose another folder, or rerun the same sweep to resume it")  # fmt: skip
        self.folder.mkdir(parents=True, exist_ok=True)
        self._lock()
        clean_stale_tmp(self.folder)  # a killed driver's half-written manifest or summary (we hold the lock)
        marker = read_marker(self.folder)
        if marker is None or LOCK not in marker["files"]:  # new, or written before the store had a lock
            atomic_write_json(self.folder / OUTPUT_MARKER, {"format": "certify-rl/output", "kind": KIND,
                                                           "files": [MANIFEST, DB, "summary.json", LOCK]})  # fmt: skip
        if not manifest.exists():
            atomic_write_json(manifest, {"format": "certify-rl/sweep", "version": 1, "keys": keys,
                                         "jobs": [j.spec() for j in jobs]})  # fmt: skip
        db = self.folder / DB
        if os.path.lexists(db) and not (db.is_file() and not db.is_symlink()):
            self.close()
            raise OutputError(f"--store {self.folder}: {DB} is not a regular file")
        try:
            self.db = sqlite3.connect(db)
            with self.db:
                self.db.execute("CREATE TABLE IF NOT EXISTS jobs (key TEXT PRIMARY KEY, spec TEXT, seconds REAL)")
                self.db.execute("CREATE TABLE IF NOT EXISTS episodes (key TEXT, episode INTEGER, seed INTEGER, "
                                + ", ".join(f"{m} REAL" for m in METRICS) + ", PRIMARY KEY (key, episode))")  # fmt: skip
            self._check_tables()
            self._held = self._check_rows()
        except (sqlite3.Error, OutputError) as e:
            self.close()
            raise (sqlite_failure(e, db) if isinstance(e, sqlite3.Error) else e) from None

    def _lock(self) -> None:
        """One driver per store: two would run the same jobs and collide on their keys. A POSIX record
        lock, not flock: it belongs to this process alone (the pool's forked workers do not inherit
        it, so they cannot hold the store after the driver is killed) and ends with the process."""
        self._lock_fd = exclusive_lock(self.folder / LOCK, f"--store {self.folder}",
                                       f"--store {self.folder} is in use by another sweep (locked); wait for it or "
                                       "choose another folder", record=True)  # fmt: skip

    def _damaged(self, what: str) -> OutputError:
        return OutputError(f"--store {self.folder}: {DB} is damaged ({what}); its results cannot be trusted: "
                           "choose another folder (or delete this one) and rerun")  # fmt: skip

    def _check_tables(self) -> None:
        for table, want in (("jobs", JOB_COLUMNS), ("episodes", EPISODE_COLUMNS)):
            have = tuple(r[1] for r in self.db.execute(f"PRAGMA table_info({table})"))
            if have != want:
                raise self._damaged(f"table {table} has the columns {', '.join(have) or 'none'}")

    def _check_rows(self) -> set[str]:
        """The planned jobs the store holds, each checked whole: its episode rows are exactly
        0..E-1 with the seeds the job flies, every value a finite number. O(rows)."""
        held = {k for (k,) in self.db.execute("SELECT key FROM jobs")} & set(self._planned)
        counts = {k: (n, lo, hi) for k, n, lo, hi in
                  self.db.execute("SELECT key, COUNT(*), MIN(episode), MAX(episode) FROM episodes GROUP BY key")}  # fmt: skip
        for k in sorted(held):
            job = self._planned[k]
            n, lo, hi = counts.get(k, (0, None, None))
            if (n, lo, hi) != (job.episodes, 0, job.episodes - 1):
                raise self._damaged(f"job {k} ({job.method}, {job.threat}, density {job.density}, seed {job.seed}, "
                                    f"block {job.block}) has {n} of its {job.episodes} episode rows")  # fmt: skip
        bad_value = " OR ".join(f"typeof({m}) NOT IN ('real', 'integer') OR abs({m}) > 1.7976931348623157e308"
                                for m in METRICS)  # fmt: skip
        for (k, episode) in self.db.execute(f"SELECT key, episode FROM episodes WHERE {bad_value} OR "
                                                   "typeof(seed) != 'integer' OR typeof(episode) != 'integer'"):  # fmt: skip
            if k in held:
                raise self._damaged(f"job {k}, episode {episode}: a value that is not a finite number")
        for (k, episode, seed) in self.db.execute("SELECT key, episode, seed FROM episodes"):
            if k in held and seed != self._planned[k].first_seed + episode:
                raise self._damaged(f"job {k}, episode {episode}: seed {seed}, not the job's "
                                    f"{self._planned[k].first_seed + episode}")  # fmt: skip
        return held

    def done(self) -> set[str]:
        return set(self._held)

    def put(self, job, result: dict[str, list], seconds: float) -> None:
        rows = [(job.key(), i, job.first_seed + i, *(float(result[m][i]) for m in METRICS)) for i in range(job.episodes)]
        if not all(math.isfinite(v) for r in rows for v in r[3:]):
            raise ValueError(f"job {job.key()} returned a value that is not a finite number")
        try:
            with self.db:  # one transaction: the job and all its episodes, or nothing
                self.db.execute("INSERT INTO jobs VALUES (?, ?, ?)", (job.key(), json.dumps(job.spec()), seconds))
                self.db.executemany(f"INSERT INTO episodes VALUES ({', '.join('?' * (3 + len(METRICS)))})", rows)
        except sqlite3.Error as e:
            raise sqlite_failure(e, self.folder / DB) from None
        self._held.add(job.key())

    def get(self, job) -> dict[str, list]:
        try:
            cur = self.db.execute(f"SELECT {', '.join(METRICS)} FROM episodes WHERE key = ? ORDER BY episode", (job.key(),))
            rows = cur.fetchall()
        except sqlite3.Error as e:
            raise sqlite_failure(e, self.folder / DB) from None
        if len(rows) != job.episodes:  # changed under us since the open's check
            raise self._damaged(f"job {job.key()} has {len(rows)} of its {job.episodes} episode rows")
        cols = list(zip(*rows, strict=True))
        return {m: list(c) for m, c in zip(METRICS, cols, strict=True)}

    def close(self) -> None:
        if self.db is not None:
            self.db.close()
            self.db = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the descriptor releases the lock
            self._lock_fd = None


def read_manifest(path: Path) -> dict:
    """A store's manifest.json (its job keys and specs), checked: OutputError (one line) if it is not one."""
    from common.files import UnreadableFile, loads_bounded, read_bytes_checked

    try:
        doc = loads_bounded(read_bytes_checked(path, "sweep manifest", 256 << 20).decode("utf-8"), str(path))
    except (UnreadableFile, UnicodeDecodeError, ValueError) as e:
        raise OutputError(f"{path} is not a sweep manifest ({' '.join(str(e).split())[:200]})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("keys"), list) or \
            not all(isinstance(k, str) and JOB_KEY.match(k) for k in doc["keys"]):  # fmt: skip
        raise OutputError(f"{path} is not a sweep manifest (its keys are not a list of job keys)")
    return doc


class MemoryStore:
    """The same interface without a folder (evaluate, compare: their outputs are written at the end)."""

    def __init__(self) -> None:
        self.results: dict[str, dict] = {}
        self.seconds: dict[str, float] = {}

    def done(self) -> set[str]:
        return set(self.results)

    def put(self, job, result: dict[str, list], seconds: float) -> None:
        self.results[job.key()] = result
        self.seconds[job.key()] = seconds

    def get(self, job) -> dict[str, list]:
        return self.results[job.key()]

    def close(self) -> None:
        pass
