"""Sweeps: a grid of independent evaluation jobs, a store that survives a kill, and the backends
that run them (a local process pool by default, Ray for a cluster).

A job is (policy, method, threat, density, seed, block of episodes, spoofing mode): a pure
function of its spec. Block b of a job with seed s and E episodes per block flies the episodes
seeded s + b·E .. s + b·E + E - 1, each in its own row with its own random streams, so the
numbers do not depend on the backend or the job order. They depend on the block size only through
float32 rounding (the actor's matrix products round differently at another batch size, and a
long spoofed episode amplifies that to about 1e-6 of its return), which is why the block size is
part of a job's key.

The store is a folder (a certify output of kind "sweep"): `manifest.json` (the sweep's job specs,
written once, atomically) and `results.sqlite` (one transaction per finished job: its spec row and
its episodes' rows; the job key is the primary key). Only the driver writes; a killed sweep loses
at most the jobs in flight, and a rerun with the same --store runs exactly the jobs it does not
hold. A store holding a different sweep is refused.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from certify.user_input import UserError
from common.outputs import OutputError
from common.progress import progress as progress_bar

from .sweep_store import DB, LOCK, MANIFEST, METRICS, MemoryStore, SweepStore  # noqa: F401  (the store's names, re-exported)

BACKENDS = ("local", "ray")


class PolicyChanged(UserError):
    """A job's policy file holds other weights than the ones the job was planned with."""


@dataclass(frozen=True)
class EvalJob:
    policy: str
    method: str
    threat: str  # none | a certify.attacks.threats spec (clean, dynamic, fixed:<β>, spoofer:<β>, random:<ε>, ...)
    density: int
    seed: int
    block: int
    episodes: int
    faithful: bool
    attacker: str = ""  # transfer: the nominal model's checkpoint; sarsa, adversary, spoofer: the learned model's sidecar
    # the policy's weights (SHA-256, as its sidecar records them) when the job was planned: part of
    # the job's key, so a store never serves one policy's results for another saved at the same
    # path, and checked when the job runs ("": not checked)
    weights: str = ""
    attacker_weights: str = ""  # transfer: the nominal model's weights digest, likewise
    # the receiver's noise σ every condition of the run flies (EnvConfig.receiver_sigma); None: the
    # policy's own env's (left out of the key then, so stores written before it keep their keys)
    receiver_sigma: float | None = None

    def spec(self) -> dict:
        return asdict(self)

    def key(self) -> str:
        """The job's identity, independent of where its files lie: a policy (or attacker) with a
        weights digest is named by the digest, not by its path, so a store resumes from another
        checkout or on a cluster whose nodes hold the files elsewhere."""
        spec = self.spec()
        if spec["receiver_sigma"] is None:
            del spec["receiver_sigma"]
        for path, digest in (("policy", "weights"), ("attacker", "attacker_weights")):
            if spec[digest]:
                del spec[path]
        return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:24]

    @property
    def first_seed(self) -> int:
        return self.seed + self.block * self.episodes

    def run(self) -> dict[str, list]:
        return run_job(self)


@dataclass(frozen=True)
class TrainJob:
    """One seed of a multi-seed training: the `certify` argument list that trains it (its own run
    directory, resumable there), run by the worker as a `python -m certify` process (the runner
    does not import the CLI, which imports it)."""

    argv: tuple[str, ...]
    out: str

    def key(self) -> str:
        return hashlib.sha256(json.dumps(list(self.argv)).encode()).hexdigest()[:24]

    def run(self) -> dict:
        import signal
        import subprocess
        import sys

        # the training process gets SIGTERM (and saves its state) when its worker dies
        r = subprocess.run([sys.executable, "-m", "certify", *self.argv], capture_output=True, text=True,
                           preexec_fn=lambda: die_with_parent(signal.SIGTERM))  # fmt: skip
        summary = Path(self.out) / "train_summary.json"
        ok = r.returncode == 0 and summary.is_file()
        return {"status": r.returncode, "error": r.stderr.strip().splitlines()[-1:] if r.returncode else [],
                "summary": json.loads(summary.read_text()) if ok else None}


def grid(methods: dict[str, str], threats: Sequence[str], densities: Sequence[int], seeds: Sequence[int],
         episodes: int, block: int, faithful: bool, attacker: str = "",
         weights: dict[str, str] | None = None, attacker_weights: str = "") -> list[EvalJob]:  # fmt: skip
    """Every (method, threat, density, seed, block) job; `episodes` per (method, threat, density,
    seed) in blocks of at most `block`; `weights`: each method's weights digest (EvalJob.weights);
    `attacker` (and its digest): the transfer threat's nominal model, given to transfer jobs only."""
    if block < 1 or episodes < 1:
        raise ValueError("episodes and block must be >= 1")
    if episodes % block:
        raise ValueError(f"episodes ({episodes}) must be a multiple of the block size ({block})")
    w = weights or {}

    def model(t: str) -> tuple[str, str]:  # only the transfer threat flies the nominal model
        return (attacker, attacker_weights) if t.startswith("transfer:") else ("", "")

    jobs = [EvalJob(str(p), m, t, int(n), int(s), b, block, faithful, *model(t)[:1], w.get(m, ""), model(t)[1])
            for m, p in methods.items() for t in threats for n in densities for s in seeds
            for b in range(episodes // block)]  # fmt: skip
    if len({j.key() for j in jobs}) != len(jobs):  # summarize would pool a job's episodes twice
        raise ValueError("the grid names one job twice (a method, threat, density or seed given twice)")
    return jobs


@functools.lru_cache(maxsize=16)
def cached_policy(path: str):
    """(bundle, NumpyPolicy) of a checkpoint, loaded once per process (a worker runs many jobs)."""
    from agents.checkpoint import load_policy
    from agents.networks import NumpyPolicy

    bundle = load_policy(path)
    return bundle, NumpyPolicy(bundle.actor)


def run_job(job: EvalJob) -> dict[str, list]:
    """The job's episodes: one list per metric (envs.rollout.EpisodeMetrics), episode order."""
    from certify.attacks.threats import Threat, ThreatContext
    from common.torch_threads import single_threaded
    from envs import EnvConfig

    with single_threaded():  # same numbers in a worker and in the driver
        bundle, policy = cached_policy(job.policy)
        found = bundle.meta.get("weights_sha256", "")
        if job.weights and found != job.weights:
            raise PolicyChanged(f"{job.policy} was replaced while the run went on (weights {found[:12]}..., planned with "
                                f"{job.weights[:12]}...); rerun")  # fmt: skip
        th = Threat.parse("clean" if job.threat == "none" else job.threat)
        receiver = {} if job.receiver_sigma is None else {"receiver_sigma": job.receiver_sigma}
        cfg = EnvConfig.from_dict({**bundle.env_config.to_dict(), "num_obstacles": job.density,
                                   "spoof_planner": job.faithful, **receiver})  # fmt: skip
        nominal = cached_policy(job.attacker)[0] if th.needs_nominal else None
        if nominal is not None and job.attacker_weights and nominal.meta.get("weights_sha256") != job.attacker_weights:
            raise PolicyChanged(f"{job.attacker} (the transfer threat's model) was replaced while the run went on; rerun")
        try:
            learned = th.kind_info.load_learned(job.attacker, bundle) if th.needs_learned_model and job.attacker else None
        except ValueError as e:  # changed since the driver checked it
            raise UserError(f"learned attack: {e}") from None
        m = th.metrics(cfg, job.episodes, job.first_seed, ThreatContext(bundle, policy, nominal, learned))
    return {k: np.asarray(getattr(m, k)).tolist() for k in METRICS}


def check_threat(text: str) -> str:
    """A job's threat: `none` (clean, envs' word) or a certify.attacks.threats spec."""
    from certify.attacks.threats import Threat

    if text == "none":
        return text
    th = Threat.parse(text)
    if th.learned:  # a learned attack is trained per victim and cached: certify attack / compare do that
        raise ValueError(f"{text!r} is a learned attack, trained per policy: run it with certify attack or certify "
                         "compare (which train and cache it), not in a sweep")  # fmt: skip
    return th.spec()


def _timed(job) -> tuple[dict, float]:
    t = time.perf_counter()
    return job.run(), time.perf_counter() - t


def run_sweep(jobs: Sequence, store, backend: str = "local", workers: int | None = None,
              address: str | None = None, progress: bool = True, desc: str = "sweep") -> list[dict]:  # fmt: skip
    """Run the jobs the store does not hold, writing each as it finishes; return every job's
    result in the order of `jobs`. workers: processes (local; 1 = in this process) or Ray CPUs.
    A job is anything with key() and run() (EvalJob, TrainJob); SweepStore holds EvalJobs."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    done = store.done()
    todo = list({j.key(): j for j in jobs if j.key() not in done}.values())
    workers = workers or os.cpu_count() or 1
    with progress_bar(total=len(jobs), initial=len(jobs) - len(todo), desc=desc, unit="job", enabled=progress) as bar:
        if todo and backend == "ray":
            _run_ray(todo, store, workers, address, bar)
        elif todo and workers == 1:
            for j in todo:
                store.put(j, *_timed(j))
                bar.update()
        elif todo:
            import multiprocessing

            # Pool, not ProcessPoolExecutor: leaving the block on any exception (a SIGTERM's
            # Terminated, Ctrl-C) terminates the workers at once; the executor's exit waited for
            # every running job (a `certify verify --jobs 2` took 63 s to stop)
            with multiprocessing.get_context("fork").Pool(min(workers, len(todo)), initializer=_worker_init) as pool:
                for j, result, seconds in pool.imap_unordered(_keyed, todo):
                    store.put(j, result, seconds)
                    bar.update()
    return [store.get(j) for j in jobs]


def _keyed(job) -> tuple:
    return (job, *_timed(job))


def _worker_init() -> None:
    """A pool worker stops on the driver's word only: SIGTERM (Pool.terminate) ends it silently
    (the driver's handler, inherited by fork, would raise and print in it), Ctrl-C is the
    driver's to handle, and it dies with the driver (a driver killed with SIGKILL used to leave
    its workers running)."""
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(signal.SIGKILL)


def die_with_parent(sig: int) -> None:
    """Linux: the calling process gets `sig` when its parent dies (prctl PR_SET_PDEATHSIG);
    elsewhere nothing."""
    import ctypes
    import sys

    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, int(sig), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


PACKAGES = ("common", "envs", "agents", "certify", "proofs_checks")  # the code a Ray worker is sent


def _learned_prefixes() -> tuple[str, ...]:
    """The file name prefixes of the learned models in a cache folder (agents.learned_cache)."""
    from certify.attacks.threats import kind_named, kinds

    return tuple(kind_named(k).cache_prefix for k in kinds(learned=True))


def job_files(job) -> dict[str, tuple[str, dict[str, bytes]]]:
    """What an EvalJob reads, as bytes read once by the driver, so that a worker needs no copy of
    the files at the same path (or at all): role ("policy", "attacker") -> (the name to load,
    {file name: bytes}). Other jobs: {}."""
    from agents.checkpoint import checkpoint_files

    if not isinstance(job, EvalJob):
        return {}
    out = {}
    for role, path in (("policy", job.policy), ("attacker", job.attacker)):
        if not path:
            continue
        p = Path(path)
        learned = p.suffix == ".json" and p.name.startswith(_learned_prefixes())
        files = [p, p.with_suffix(".safetensors")] if learned else checkpoint_files(p)
        out[role] = (files[0].name, {f.name: f.read_bytes() for f in files})
    return out


def _materialized(files: dict[str, bytes]) -> Path:
    """A folder on this node holding `files` (named by their content's digest: written once,
    atomically, and shared by every job that ships the same files)."""
    import tempfile

    from common.atomic_io import atomic_write_bytes

    digest = hashlib.sha256(b"".join(hashlib.sha256(n.encode() + b"\0" + b).digest()
                                     for n, b in sorted(files.items()))).hexdigest()[:32]  # fmt: skip
    folder = Path(tempfile.gettempdir()) / "certify-ray" / digest
    for name, data in files.items():
        if not (folder / name).is_file() or (folder / name).read_bytes() != data:
            atomic_write_bytes(folder / name, data)
    return folder


def _run_shipped(job, files: dict) -> tuple[dict, float]:
    """A Ray task: the job with its policy and attacker read from this node's copies of the
    shipped bytes (the job's key names digests, not paths, so its result is stored under it)."""
    import dataclasses

    if files:
        job = dataclasses.replace(job, **{role: str(_materialized(data) / name) for role, (name, data) in files.items()})
    return _timed(job)


def _run_ray(todo: list, store, workers: int, address: str | None, bar) -> None:
    """The jobs as Ray tasks. The code goes with them (runtime_env py_modules: this checkout's
    packages; the workers need only the same third-party packages installed), and so do the
    policy and attacker files (their bytes, through the object store: see `job_files`)."""
    try:
        import ray
    except ImportError:
        raise OutputError("the ray backend needs Ray: pip install '.[ray]'") from None
    started = not ray.is_initialized()
    if started:
        root = Path(__file__).resolve().parents[2]
        env = {"py_modules": [str(root / p) for p in PACKAGES], "excludes": ["__pycache__", "*.pyc"]}
        kw = {"address": address} if address else {"num_cpus": workers, "include_dashboard": False}
        ray.init(log_to_driver=False, runtime_env=env, **kw)
    try:
        remote = ray.remote(num_cpus=1)(_run_shipped)
        shipped: dict[tuple, object] = {}  # one object-store copy per (policy, attacker)
        pending = {}
        for j in todo:
            where = (getattr(j, "policy", ""), getattr(j, "attacker", ""))
            if where not in shipped:
                shipped[where] = ray.put(job_files(j))
            pending[remote.remote(j, shipped[where])] = j
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                store.put(pending.pop(ref), *ray.get(ref))
                bar.update()
    finally:
        if started:
            ray.shutdown()


def summarize(jobs: Sequence[EvalJob], results: Sequence[dict]) -> dict:
    """Per (method, threat, density): the metrics' mean, std and sem over every seed and block."""
    from envs.rollout import spread

    groups: dict[tuple, list[dict]] = {}
    for j, r in zip(jobs, results, strict=True):
        groups.setdefault((j.method, j.threat, j.density), []).append(r)
    out = {}
    for (m, t, n), rs in groups.items():
        cols = {k: np.concatenate([np.asarray(r[k], dtype=np.float64) for r in rs]) for k in METRICS}
        e = len(cols["reward"])
        out[f"{m}|{t}|{n}"] = {"method": m, "threat": t, "density": n, "episodes": e,
                               **{k: spread(v) for k, v in cols.items()}}  # fmt: skip
    return out


def metrics_from(result: dict):
    """envs.rollout.EpisodeMetrics of one job's result (for the commands that print its rows)."""
    from envs.rollout import EpisodeMetrics

    types = {f.name: (bool if f.name == "success" else np.int64 if f.name in ("steps", "conflict_steps") else float)
             for f in fields(EpisodeMetrics)}  # fmt: skip
    return EpisodeMetrics(**{k: np.asarray(result[k]).astype(types[k]) for k in METRICS})
