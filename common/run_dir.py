"""Training run directories: written to for a long time, so not staged like other outputs
(common.outputs) but marked as certify's (`.certify-run.json`) and locked while a training writes."""

from __future__ import annotations

import fcntl
import os
import re
from collections.abc import Iterable
from pathlib import Path

from .atomic_io import atomic_write_json
from .outputs import RUN_LOCK, RUN_MARKER, OutputError, check_folder_path, check_parent_writable, exclusive_lock

OWN_RUN_FILES = ("policy.safetensors", "policy.json", "train_state.json", "train_log.json", "train_summary.json",
                 "stage_log.json")  # fmt: skip
# the training state's tensors, in a file named by their hash (agents.checkpoint.save_train_state)
STATE_TENSORS = re.compile(r"^train_state\.[0-9a-f]{16}\.safetensors$")
LEGACY_STATE_TENSORS = "train_state.safetensors"  # before the tensors file was named by its hash


def state_tensor_files(directory: str | os.PathLike) -> list[Path]:
    """The training-state tensor files in `directory` (current and legacy names)."""
    return [p for p in Path(directory).glob("train_state*.safetensors")
            if STATE_TENSORS.match(p.name) or p.name == LEGACY_STATE_TENSORS]  # fmt: skip


class RunDir:
    """A training run directory: marked as certify's, locked while a training writes to it.

    `RunDir(out, algorithm, resume=..., force=..., inputs=[...])` refuses a non-empty folder that
    is not a certify run (e.g. a shipped policy's folder), an existing run unless `resume` (continue)
    or `force` (start over: certify's own files there are deleted, nothing else), and a run that
    another process holds (exclusive `flock`, released when the process ends, even by kill -9).
    """

    def __init__(self, out: str | os.PathLike, algorithm: str, *, resume: bool = False, force: bool = False,
                 inputs: Iterable = ()) -> None:  # fmt: skip
        self.out = Path(out)
        self.algorithm = algorithm
        self._lock_fd: int | None = None
        out = self.out
        entries = [e for e in check_folder_path(out, inputs, "--out") if e != RUN_LOCK]
        self.existing = bool(entries)
        if entries and not (out / RUN_MARKER).is_file():
            raise OutputError(f"--out {out} is not empty and is not a certify training run; "
                              "choose another folder (nothing was written)")  # fmt: skip
        check_parent_writable(out)
        if self.existing and not (resume or force):
            raise OutputError(f"{out} already holds a run; pass --resume to continue it, --force to start over, "
                              "or choose another --out")  # fmt: skip
        self.resume = resume and self.existing
        self.force = force

    def __enter__(self) -> RunDir:
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock_fd = exclusive_lock(self.out / RUN_LOCK, f"--out {self.out}",
                                       f"{self.out} is in use by another training (locked); wait for it or choose "
                                       "another --out")  # fmt: skip
        # __exit__ does not run when __enter__ raises (a signal, a failing write): give the lock back
        try:
            from .atomic_io import clean_stale_tmp

            clean_stale_tmp(self.out)
            if self.force and self.existing:
                self._remove_own_files()
            atomic_write_json(self.out / RUN_MARKER, {"format": "certify-rl/run", "algorithm": self.algorithm})
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _remove_own_files(self) -> None:
        for name in OWN_RUN_FILES:
            (self.out / name).unlink(missing_ok=True)
        for p in [*self.out.glob("stage_[0-9][0-9].safetensors"), *self.out.glob("stage_[0-9][0-9].json"),
                  *state_tensor_files(self.out)]:  # fmt: skip
            p.unlink()

    def __exit__(self, *exc) -> bool:
        if self._lock_fd is not None:
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None
        return False
