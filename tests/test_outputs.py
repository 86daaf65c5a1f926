"""No data loss: what every writing command may and may not do to a folder it is pointed at."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common.atomic_io import atomic_write_text, clean_stale_tmp
from common.outputs import OUTPUT_MARKER, OutputError, StagedOutput, clean_stale_staging
from common.run_dir import RunDir

ROOT = Path(__file__).resolve().parents[1]


def certify(*args, cwd=ROOT, timeout=300):
    return subprocess.run([sys.executable, "-m", "certify", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout)  # fmt: skip


def _write(folder: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text(text)


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file() and not p.is_symlink()}


# -- the staged output ------------------------------------------------------------------------------


def test_a_users_folder_is_refused_and_left_as_it_was(tmp_path):
    user = tmp_path / "mine"
    user.mkdir()
    _write(user, {"thesis.tex": "years of work", "data/x.csv": "1,2"})
    before = _tree(user)
    with pytest.raises(OutputError, match="not a previous report"):
        StagedOutput(user, "report")
    assert _tree(user) == before


def test_a_previous_output_is_replaced_whole_and_only_its_files_go(tmp_path):
    out = tmp_path / "rep"
    with StagedOutput(out, "report") as tmp:
        _write(tmp, {"a.md": "old", "figures/f.png": "old", "gone.txt": "only in the old one"})
    with StagedOutput(out, "report") as tmp:
        _write(tmp, {"a.md": "new", "figures/f.png": "new"})
    assert _tree(out) == {"a.md": b"new", "figures/f.png": b"new", OUTPUT_MARKER: (out / OUTPUT_MARKER).read_bytes()}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]  # no staging or old folder left


def test_a_previous_output_with_a_file_certify_did_not_write_is_refused(tmp_path):
    out = tmp_path / "rep"
    with StagedOutput(out, "report") as tmp:
        _write(tmp, {"a.md": "old"})
    (out / "notes.txt").write_text("the user's")
    with pytest.raises(OutputError, match="notes.txt"):
        StagedOutput(out, "report")
    with pytest.raises(OutputError, match="not a previous compare"):
        StagedOutput(tmp_path / "rep", "compare")  # another kind of output
    assert (out / "notes.txt").read_text() == "the user's"


def test_a_failure_while_writing_keeps_the_previous_output_and_leaves_no_staging(tmp_path):
    out = tmp_path / "rep"
    with StagedOutput(out, "report") as tmp:
        _write(tmp, {"a.md": "old"})
    with pytest.raises(RuntimeError), StagedOutput(out, "report") as tmp:
        _write(tmp, {"a.md": "half"})
        raise RuntimeError("killed mid-report")
    assert (out / "a.md").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_symlinks_files_and_input_folders_are_refused(tmp_path):
    target = tmp_path / "real"
    target.mkdir()
    link = tmp_path / "link"
    link.symlink_to(target)
    with pytest.raises(OutputError, match="symbolic link"):
        StagedOutput(link, "report")
    assert link.is_symlink()
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError, match="not a directory"):
        StagedOutput(f, "report")
    pol = tmp_path / "policy"
    pol.mkdir()
    (pol / "policy.safetensors").write_text("w")
    for bad in (pol, tmp_path, pol / "."):
        with pytest.raises(OutputError, match="folder of input"):
            StagedOutput(bad, "report", inputs=[pol / "policy.safetensors"])
    with pytest.raises(OutputError, match="is not a directory"):
        StagedOutput("/dev/null/x", "report")


def test_a_staging_folder_of_a_killed_run_is_cleaned_and_a_live_ones_is_not(tmp_path):
    out = tmp_path / "rep"
    dead = tmp_path / ".rep.certify-99999999-abcd"
    dead.mkdir()
    (dead / ".certify-staging").write_text("99999999")
    live = tmp_path / ".rep.certify-1-abcd"
    live.mkdir()
    (live / ".certify-staging").write_text(str(os.getpid()))
    clean_stale_staging(out)
    assert not dead.exists() and live.exists()


# -- training run directories ------------------------------------------------------------------------


def test_a_run_dir_refuses_a_foreign_folder_and_an_existing_run_without_resume_or_force(tmp_path):
    shipped_like = tmp_path / "ddpg"
    shipped_like.mkdir()
    _write(shipped_like, {"policy.safetensors": "w", "policy.json": "{}"})
    with pytest.raises(OutputError, match="not a certify training run"):
        RunDir(shipped_like, "ddpg", force=True)
    run = tmp_path / "run"
    with RunDir(run, "ddpg"):
        _write(run, {"policy.json": "{}", "stage_01.json": "{}"})
    (run / "my_notes.txt").write_text("keep")
    with pytest.raises(OutputError, match="--resume"):
        RunDir(run, "ddpg")
    with RunDir(run, "ddpg", force=True):
        pass
    assert (run / "my_notes.txt").read_text() == "keep"  # --force deletes certify's files only
    assert not (run / "policy.json").exists() and not (run / "stage_01.json").exists()


def test_a_second_training_on_the_same_run_dir_is_locked_out(tmp_path):
    run = tmp_path / "run"
    with RunDir(run, "ddpg"):
        with pytest.raises(OutputError, match="in use by another training"):
            with RunDir(run, "ddpg", resume=True):
                pass
    with RunDir(run, "ddpg", resume=True):  # released when the first one ended
        pass


def test_leftover_temp_files_of_a_killed_write_are_cleaned_on_the_next_start(tmp_path):
    run = tmp_path / "run"
    with RunDir(run, "ddpg"):
        atomic_write_text(run / "policy.json", "{}")
    stale = run / ".policy.safetensors.ab12_xyz.tmp"
    stale.write_bytes(b"half a file")
    user = run / ".my.tmp"  # not of the atomic writer's form: not ours
    user.write_text("x")
    with RunDir(run, "ddpg", resume=True):
        pass
    assert not stale.exists() and user.exists()
    assert clean_stale_tmp(tmp_path / "absent") == []


@pytest.mark.slow
def test_train_refuses_to_overwrite_a_shipped_policy(tmp_path):
    import shutil

    dst = tmp_path / "ddpg"
    shutil.copytree(ROOT / "policies" / "ddpg", dst)
    before = _tree(dst)
    for extra in ([], ["--force"]):
        r = certify("train", "ddpg", "--preset", "smoke", "--out", str(dst), "--quiet", *extra)
        assert r.returncode == 2 and "not a certify training run" in r.stderr and r.stderr.count("\n") == 1
    assert _tree(dst) == before


# -- every writing command checks its output before the work ---------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    "args",
    [
        ["evaluate", "--policy", "policies/ddpg", "--episodes", "100000", "--out", "/dev/null/x"],
        ["evaluate", "--policy", "policies/ddpg", "--episodes", "100000", "--out", "."],
        ["evaluate", "--policy", "policies/ddpg", "--episodes", "100000", "--out", "policies/ddpg"],
        ["report", "--episodes", "100000", "--out", "README.md"],
        ["report", "--episodes", "100000", "--out", "."],
        ["report", "--episodes", "100000", "--out", "policies"],
        ["report", "--episodes", "100000", "--out", ""],
        ["compare", "--episodes", "100000", "--out", "/dev/null/x"],
        ["compare", "--episodes", "100000", "--out", "o", "--results", "docs"],
        ["forgetting", "--policy", "policies/ddpg", "--episodes", "100000", "--out", "agents"],
        ["rollout", "--episodes", "100000", "--json", "docs"],
        # permission bits pass (root) but nothing can be created there: probed, not guessed
        ["evaluate", "--policy", "policies/ddpg", "--episodes", "100000", "--out", "/proc/certify-out"],
        ["verify", "--patterns", "1", "--samples", "1000000", "--out", "/sys/certify-out"],
        ["rollout", "--episodes", "100000", "--json", "/proc/certify.json"],
        # a name the file system takes, but not with the staging folder's suffix
        ["verify", "--patterns", "1", "--samples", "1000000", "--out", "v" * 230],
        ["rollout", "--episodes", "100000", "--json", "r" * 230 + ".json"],
        ["verify", "--patterns", "1", "--samples", "1000000", "--out", "n" * 300 + "/sub"],
    ],
)
def test_a_bad_output_path_is_refused_in_one_line_before_the_work(args):
    t0 = time.perf_counter()
    r = certify(*args, timeout=60)
    assert r.returncode == 2 and r.stderr.startswith("certify: error:") and r.stderr.count("\n") == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert time.perf_counter() - t0 < 30  # 100000 episodes would take far longer: nothing ran


@pytest.mark.slow
def test_sigterm_during_a_report_leaves_nothing_behind(tmp_path):
    out = tmp_path / "rep"
    proc = subprocess.Popen([sys.executable, "-m", "certify", "report", "--episodes", "3", "--attacks", "fixed:1",
                             "--noise-policies", "1", "--no-lipsdp", "--quiet", "--policy", str(ROOT / "policies" / "ddpg"),
                             "--population-episodes", "20", "--smoothing", "none", "--threats", "none", "--out", str(out)], cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.time() + 300  # generous: the suite runs two workers on two cores
    while not any(p.name.startswith(".rep.certify-") for p in tmp_path.iterdir()):  # the staging phase
        if proc.poll() is not None:
            pytest.fail(f"the report ended (status {proc.returncode}) before it was signalled: {proc.stderr.read()[-500:]}")
        assert time.time() < deadline, "the report did not reach its staging phase in 300 s"
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    if proc.returncode == 0:  # the signal came after the work: the report must then be whole (below)
        assert (out / "report.json").is_file()
    else:
        assert proc.returncode == 143 and "terminated" in err, (proc.returncode, err[-500:])
    left = sorted(p.name for p in tmp_path.iterdir())  # no staging folder, no .hypothesis, no half report
    if left:  # the signal came after the final rename: then the report is whole
        from common.outputs import read_marker

        assert left == ["rep"]
        marker = read_marker(out)
        assert marker is not None and all((out / f).is_file() for f in marker["files"])


def test_a_sigterm_masked_by_a_failing_cleanup_still_exits_as_terminated(monkeypatch, capsys):
    from certify.cli import dispatch as cli_dispatch
    from certify.cli import main as cli
    from common import signals

    def command(args):
        try:
            os.kill(os.getpid(), signal.SIGTERM)  # the handler raises Terminated here
            time.sleep(5)
        finally:
            raise ValueError("Can't close the ZIP file while there is an open writing handle on it")

    monkeypatch.setattr(signals, "_requested", False)  # restored after the test: it is process-wide
    monkeypatch.setattr(cli_dispatch, "cmd_proofs", command)
    assert cli.main(["proofs"]) == 143
    err = capsys.readouterr().err
    assert "terminated" in err and "Traceback" not in err


def test_a_file_output_into_an_inputs_folder_is_refused(tmp_path):
    from common.outputs import check_output_file

    pol = tmp_path / "policy"
    pol.mkdir()
    (pol / "policy.json").write_text("{}")
    with pytest.raises(OutputError, match="folder of input"):
        check_output_file(pol / "policy.json", inputs=[pol], flag="--results")  # would overwrite the sidecar
    check_output_file(tmp_path / "RESULTS.md", inputs=[pol], flag="--results")  # beside it is fine


def test_a_signal_inside_enter_leaves_no_staging_folder_and_no_held_lock(tmp_path, monkeypatch):
    """`with` does not call __exit__ when __enter__ raises: a SIGTERM that lands right after the
    staging folder is made (when the folder first appears, as a watcher sees it) or after a run's
    lock is taken must clean up in __enter__ itself (the flaky CI failure of the SIGTERM-during-
    a-report test, made deterministic)."""
    import pathlib

    from common import outputs, signals

    real = pathlib.Path.write_text

    def signalled(self, *a, **k):
        if self.name == outputs.STAGING_MARKER:
            raise signals.Terminated()
        return real(self, *a, **k)

    monkeypatch.setattr(pathlib.Path, "write_text", signalled)
    with pytest.raises(signals.Terminated):
        with StagedOutput(tmp_path / "rep", "report"):
            pass
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    monkeypatch.undo()

    def failing(*a, **k):
        raise signals.Terminated()

    from common import run_dir

    monkeypatch.setattr(run_dir, "atomic_write_json", failing)
    with pytest.raises(signals.Terminated):
        with RunDir(tmp_path / "run", "ddpg"):
            pass
    monkeypatch.undo()
    with RunDir(tmp_path / "run", "ddpg"):  # the lock was given back
        pass


def test_an_os_error_during_the_work_ends_in_one_line_and_keeps_the_previous_output(tmp_path, monkeypatch, capsys):
    """A full disk (ENOSPC) while writing: one line and exit 1, never a traceback; the previous
    output stays whole and no staging folder is left."""
    import errno

    from certify.cli import dispatch as cli_dispatch
    from certify.cli import main as cli

    out = tmp_path / "o"
    with StagedOutput(out, "rollout") as tmp:
        (tmp / "old.txt").write_text("old")

    def command(args):
        with StagedOutput(out, "rollout") as tmp:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp / "new.txt"))

    monkeypatch.setattr(cli_dispatch, "cmd_proofs", command)
    assert cli.main(["proofs"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("certify: error: No space left on device: ") and err.count("\n") == 1, err
    assert (out / "old.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]


def test_a_closed_stdout_ends_quietly(monkeypatch, capsys):
    from certify.cli import dispatch as cli_dispatch
    from certify.cli import main as cli

    def command(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(cli_dispatch, "cmd_proofs", command)
    monkeypatch.setattr(sys, "stdout", sys.stdout)  # main replaces it with /dev/null: restored after
    assert cli.main(["proofs"]) == 141
    assert "Traceback" not in capsys.readouterr().err


def test_a_parent_swapped_for_a_link_mid_run_leaves_no_staging_folder(tmp_path):
    """The staging folder is made and removed through the parent held open: when the parent's path
    is swapped for a link during the run, nothing is committed and no `.o.certify-*` stays behind,
    neither in the original parent (moved aside) nor where the link points."""
    import os

    from common.outputs import OutputError, StagedOutput

    parent, moved, elsewhere = tmp_path / "p", tmp_path / "p-moved", tmp_path / "elsewhere"
    parent.mkdir()
    elsewhere.mkdir()
    staged = StagedOutput(parent / "o", "report")
    with pytest.raises(OutputError, match="parent folder was replaced"), staged as tmp:
        (tmp / "report.md").write_text("x")
        os.rename(parent, moved)
        os.symlink(elsewhere, parent)
    for d in (moved, elsewhere):
        assert sorted(p.name for p in d.iterdir()) == [], d
    # and an exception inside the run, after such a swap, removes the staging folder too
    os.unlink(parent)
    os.rmdir(moved)
    parent.mkdir()
    with pytest.raises(RuntimeError), StagedOutput(parent / "o", "report") as tmp:
        os.rename(parent, moved)
        os.symlink(elsewhere, parent)
        raise RuntimeError("the run failed")
    assert sorted(p.name for p in moved.iterdir()) == [] and sorted(p.name for p in elsewhere.iterdir()) == []


@pytest.mark.parametrize("text, shown_as", [
    ("evil\u202egnp.exe", "evil<U+202E>gnp.exe"),
    ("a\u2066b\u2069c\u200fd\u061ce", "a<U+2066>b<U+2069>c<U+200F>d<U+061C>e"),
    ("zero\u200bwidth", "zero<U+200B>width"),
    ("line\nbreak\x85next\u2028sep", "line break next sep"),
    ("plain ascii", "plain ascii"),
    ("Größe ε σ", "Größe ε σ"),
])  # fmt: skip
def test_shown_text_writes_out_every_format_character_and_flattens_controls(text, shown_as):
    from common.shown_text import shown

    assert shown(text) == shown_as
