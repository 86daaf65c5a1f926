"""Output folders that never lose a user's data.

The rule every writing command follows: the tool deletes, moves or overwrites only what it wrote
itself. A folder of outputs carries a marker (`.certify-output.json`) that names its kind and
every file the tool put there. `--out DIR` is accepted when DIR does not exist, is an empty
folder, or is a previous output of the same kind holding nothing but the files its marker lists;
anything else (a user's folder, a symlink, a file, a policy's folder) is refused before any work
starts. The new output is built in a hidden staging folder beside DIR and swapped in at the end,
so a failed or interrupted run leaves the previous output untouched and no staging folder behind.

A training run directory is written to for a long time, so it is not staged: it carries its own
marker (`.certify-run.json`) and an exclusive lock (common.run_dir.RunDir).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import secrets
import shutil
import stat
from collections.abc import Iterable, Sequence
from pathlib import Path

from . import signals
from .atomic_io import atomic_write_json, temp_file_target
from .files import UnreadableFile, loads_bounded, open_own_file

OUTPUT_MARKER = ".certify-output.json"
STAGING_MARKER = ".certify-staging"
RUN_MARKER = ".certify-run.json"
RUN_LOCK = ".certify-run.lock"
FORMAT = "certify-rl/output"


class OutputError(ValueError):
    """An output path the tool refuses to write (message: one line)."""


# -- checks -------------------------------------------------------------------------------------


def _folder_of(p: Path) -> Path:
    p = Path(p)
    return p if p.is_dir() else p.parent


def check_not_over_inputs(out: Path, inputs: Iterable[str | os.PathLike | None], flag: str = "--out") -> None:
    """Refuse `out` if it is the folder of an input file or contains it (writing there, or replacing
    it, could overwrite or delete the input). A subfolder of the input's folder is allowed."""
    target = Path(os.path.abspath(out))
    real = target.resolve()
    for inp in inputs:
        if inp is None:
            continue
        folder = _folder_of(Path(inp)).resolve()
        for t in {target, real}:
            if t == folder or folder.is_relative_to(t):
                raise OutputError(f"{flag} {out} would write into or over {folder}, the folder of input {inp}")


# what the tool adds to a name for its staging folder, its moved-aside previous output or an
# atomic write's temp file (".NAME.certify-old-PID-HEX8", ".NAME.XXXXXXXX.tmp"): at most this long
NAME_SUFFIX_MAX = 40


def check_parent_writable(out: Path, flag: str = "--out") -> None:
    """The nearest existing ancestor of `out` must be a folder where this process can create a
    folder (probed: permission bits do not tell a read-only or pseudo file system, /proc or /sys,
    and root passes every access check), and each name on the way must leave room for the
    suffixes the tool adds (so `/dev/null/x`, a read-only place or an over-long name fails now,
    not after the work)."""
    target = Path(os.path.abspath(out))
    parent = target.parent
    while not os.path.lexists(parent):
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"{flag} {out}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{flag} {out}: {parent} is not writable")
    try:
        limit = os.pathconf(parent, "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    for part in target.relative_to(parent).parts:
        if len(os.fsencode(part)) > limit - NAME_SUFFIX_MAX:
            raise OutputError(f"{flag} {out}: the name {part[:24]}... is longer than {limit - NAME_SUFFIX_MAX} bytes "
                              f"(this file system allows {limit}, and certify adds up to {NAME_SUFFIX_MAX} for its temporary names)")  # fmt: skip
    probe = parent / f".certify-probe-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        probe.mkdir()
    except OSError as e:
        raise OutputError(f"{flag} {out}: cannot create anything in {parent} ({e.strerror})") from None
    finally:  # also when a signal lands right after the mkdir
        with contextlib.suppress(OSError):
            probe.rmdir()


def _listed_tree(root: Path) -> set[str]:
    """Every entry under root (relative, '/'-separated); symlinks are not followed."""
    found = set()
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        rel = Path(dirpath).relative_to(root)
        for n in dirnames + filenames:
            found.add((rel / n).as_posix())
    return found


def read_marker(folder: Path) -> dict | None:
    m = folder / OUTPUT_MARKER
    try:
        if not stat.S_ISREG(m.lstat().st_mode) or m.lstat().st_size > (1 << 20):
            return None
        doc = loads_bounded(m.read_text(encoding="utf-8"), str(m), max_depth=8)
    except (OSError, ValueError, UnicodeDecodeError, RecursionError):
        return None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or not isinstance(doc.get("files"), list):
        return None
    if not all(isinstance(f, str) for f in doc["files"]):
        return None
    return doc


def _allowed(files: Sequence[str]) -> set[str]:
    allowed = {OUTPUT_MARKER}
    for f in files:
        parts = Path(f).parts
        for i in range(1, len(parts) + 1):
            allowed.add(Path(*parts[:i]).as_posix())
    return allowed


def _own_leftover(root: Path, entry: str, allowed: set[str]) -> bool:
    """What a kill -9 of certify may leave beside a listed file: the temp file of an atomic write of
    it (common.atomic_io names it `.<name>.<8 chars>.tmp`) or SQLite's journal of a listed database
    (`<name>.sqlite-journal`, `-wal`, `-shm`), which SQLite itself rolls back on the next open.
    Regular files only: a link or a folder of that name is not something certify wrote."""
    try:
        if not stat.S_ISREG(os.lstat(root / entry).st_mode):
            return False
    except OSError:
        return False
    p = Path(entry)
    target = temp_file_target(p.name)
    if target is not None and (p.parent / target).as_posix() in allowed:
        return True
    base, dash, side = p.name.rpartition("-")
    return (bool(dash) and base.endswith(".sqlite") and side in ("journal", "wal", "shm")
            and (p.parent / base).as_posix() in allowed)  # fmt: skip


def check_folder_path(out: Path, inputs: Iterable, flag: str) -> list[str]:
    """The checks every output folder passes (named, not over an input, not a link, a folder if it
    exists); returns its entries ([] if it does not exist)."""
    if str(out).strip() == "":
        raise OutputError(f"{flag} must name a folder")
    check_not_over_inputs(out, inputs, flag)
    if os.path.islink(out):
        raise OutputError(f"{flag} {out} is a symbolic link; name a real folder")
    if not os.path.lexists(out):
        return []
    if not out.is_dir():
        raise OutputError(f"{flag} {out} exists and is not a directory")
    return os.listdir(out)


def check_output_dir(out: Path, kind: str, inputs: Iterable = (), flag: str = "--out", in_place: bool = False) -> None:
    """Raise OutputError unless `out` may receive an output of `kind` (see the module docstring).
    `in_place`: an output written in its folder rather than staged (the sweep store), whose killed
    writer may have left its own leftovers beside its listed files (see `_own_leftover`)."""
    out = Path(out)
    entries = check_folder_path(out, inputs, flag)
    if os.path.lexists(out):
        if entries:
            marker = read_marker(out)
            if marker is None or marker.get("kind") != kind:
                raise OutputError(f"{flag} {out} is not empty and is not a previous {kind} output of certify; "
                                  "choose another folder (nothing was written)")  # fmt: skip
            # an entry "name/" is a training run directory certify owns: it carries its own run marker
            # and rules (RunDir), so what lies inside it is that run's, not the user's
            runs = [f.rstrip("/") for f in marker["files"] if f.endswith("/") and (out / f / RUN_MARKER).is_file()]
            allowed = _allowed(marker["files"])
            tree = _listed_tree(out)
            # certify writes no links: one in its output (its lock file, a listed name) was planted,
            # and reopening or replacing it could reach a file outside the folder
            links = sorted(e for e in tree if os.path.islink(out / e))
            if links:
                raise OutputError(f"{flag} {out} holds {links[0]!r}, a symbolic link certify did not write; "
                                  "remove it or choose another folder (nothing was written)")  # fmt: skip
            extra = sorted(e for e in tree - allowed
                           if not any(e.startswith(r + "/") for r in runs) and not (in_place and _own_leftover(out, e, allowed)))  # fmt: skip
            if extra:
                raise OutputError(f"{flag} {out} holds {extra[0]!r}, which certify did not write; "
                                  "move it or choose another folder (nothing was written)")  # fmt: skip
        if not os.access(out, os.W_OK | os.X_OK):
            raise OutputError(f"{flag} {out} is not writable")
    check_parent_writable(out, flag)


def check_output_file(path: Path, inputs: Iterable = (), flag: str = "--out") -> None:
    """A single output file: it may replace a regular file (atomically), never a folder, a link, or
    anything in the folder of an input."""
    path = Path(path)
    if str(path).strip() == "" or path.name in ("", ".", ".."):
        raise OutputError(f"{flag} must name a file")
    if os.path.islink(path):
        raise OutputError(f"{flag} {path} is a symbolic link; name a regular file")
    if os.path.lexists(path) and not stat.S_ISREG(os.lstat(path).st_mode):
        raise OutputError(f"{flag} {path} exists and is not a regular file")
    parent = Path(os.path.abspath(path)).parent.resolve()
    for inp in inputs:  # a file written into an input's folder could overwrite the input
        if inp is not None and parent == _folder_of(Path(inp)).resolve():
            raise OutputError(f"{flag} {path} would write into {parent}, the folder of input {inp}")
    check_parent_writable(path, flag)


# -- staging ------------------------------------------------------------------------------------


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_staging(out: Path) -> None:
    """Remove staging folders for `out` left by killed runs (their marker names a dead pid)."""
    parent = Path(os.path.abspath(out)).parent
    if not parent.is_dir():
        return
    prefix = f".{out.name}.certify-"
    for entry in parent.iterdir():
        if not entry.name.startswith(prefix) or entry.is_symlink() or not entry.is_dir():
            continue
        tag = entry / STAGING_MARKER
        try:
            pid = int(tag.read_text().strip())
        except (OSError, ValueError):
            continue  # not ours
        if not _pid_alive(pid):
            shutil.rmtree(entry, ignore_errors=True)


def _remove_listed(folder: Path, files: Sequence[str]) -> None:
    """Delete the listed files of a previous output, then the folders they leave empty."""
    for f in [*files, OUTPUT_MARKER]:
        p = folder / f
        if os.path.lexists(p) and not p.is_dir():
            p.unlink()
    dirs = sorted({(folder / f).parent for f in files}, key=lambda d: len(d.parts), reverse=True)
    for d in [*dirs, folder]:
        try:
            d.rmdir()
        except OSError as e:
            if e.errno not in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOENT):
                raise


class StagedOutput:
    """`with StagedOutput(out, "report", inputs=[policy]) as tmp: ...write into tmp...`

    Checks `out` on construction (so the error comes before any work), builds in a staging folder,
    and on success swaps it in; on any exception or signal the staging folder is removed.
    """

    def __init__(self, out: str | os.PathLike, kind: str, inputs: Iterable = (), flag: str = "--out") -> None:
        self.out, self.kind, self.flag = Path(out), kind, flag
        self.inputs = list(inputs)
        check_output_dir(self.out, kind, self.inputs, flag)
        self.tmp: Path | None = None
        self._parent_fd: int | None = None

    def __enter__(self) -> Path:
        clean_stale_staging(self.out)
        parent = Path(os.path.abspath(self.out)).parent
        parent.mkdir(parents=True, exist_ok=True)
        tmp = parent / f".{self.out.name}.certify-{os.getpid()}-{secrets.token_hex(4)}"
        # the parent is held open: if its path is swapped (for a link, say) during the run, the
        # staging folder is still found, and removed, where it was made
        self._parent_fd = os.open(parent, os.O_RDONLY | os.O_DIRECTORY | getattr(os, "O_CLOEXEC", 0))
        # __exit__ does not run when __enter__ raises: a signal between the mkdir and the return
        # (the moment a staging folder first appears) must remove the folder here
        try:
            os.mkdir(tmp.name, dir_fd=self._parent_fd)
            self.tmp = tmp
            (tmp / STAGING_MARKER).write_text(str(os.getpid()))
        except BaseException:
            self._remove_staging(tmp)
            raise
        return tmp

    def _remove_staging(self, tmp: Path) -> None:
        """Remove the staging folder through the held parent, then let the parent go."""
        fd, self._parent_fd = self._parent_fd, None
        if fd is None:
            return
        try:
            shutil.rmtree(tmp.name, ignore_errors=True, dir_fd=fd)
        finally:
            os.close(fd)

    def _same_parent(self) -> bool:
        """Whether the path of --out's parent still names the folder the run was staged in."""
        try:
            now = os.stat(Path(os.path.abspath(self.out)).parent)
        except OSError:
            return False
        held = os.fstat(self._parent_fd)
        return (now.st_dev, now.st_ino) == (held.st_dev, held.st_ino)

    def __exit__(self, exc_type, exc, tb) -> bool:
        tmp = self.tmp
        assert tmp is not None
        if exc_type is not None:
            self._remove_staging(tmp)
            return False
        try:
            if not self._same_parent():
                raise OutputError(f"{self.flag} {self.out}: its parent folder was replaced during the run "
                                  "(nothing was written)")  # fmt: skip
            self._commit(tmp)
        except BaseException:
            self._remove_staging(tmp)
            raise
        self._remove_staging(tmp)  # gone after the commit's rename: only lets the parent go
        return False

    def _commit(self, tmp: Path) -> None:
        if signals.requested():
            raise signals.Terminated()
        (tmp / STAGING_MARKER).unlink()
        files = sorted(f for f in _listed_tree(tmp) if not (tmp / f).is_dir())
        atomic_write_json(tmp / OUTPUT_MARKER, {"format": FORMAT, "kind": self.kind, "files": files})
        check_output_dir(self.out, self.kind, self.inputs, self.flag)  # again: it may have changed meanwhile
        out = Path(os.path.abspath(self.out))
        if not os.path.lexists(out):
            os.rename(tmp, out)
            return
        previous = read_marker(out)
        if previous is None:  # an empty folder
            out.rmdir()
            os.rename(tmp, out)
            return
        old = out.parent / f".{out.name}.certify-old-{os.getpid()}-{secrets.token_hex(4)}"
        os.rename(out, old)
        os.rename(tmp, out)
        _remove_listed(old, previous["files"])


# -- locks ----------------------------------------------------------------------------------------


def exclusive_lock(path: Path, where: str, busy: str, record: bool = False) -> int:
    """The descriptor of `path` (created if missing, never through a link) holding an exclusive
    non-blocking lock; OutputError(`busy`) when another process holds it. `record`: a POSIX record
    lock (lockf: this process's alone, not inherited by forked children) instead of flock."""
    try:
        fd = open_own_file(path)
    except UnreadableFile as e:
        raise OutputError(f"{where}: {e}") from None
    try:
        (fcntl.lockf if record else fcntl.flock)(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise OutputError(busy) from None
    except BaseException:
        os.close(fd)
        raise
    return fd
