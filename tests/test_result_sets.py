"""Result sets replaced whole or not at all (limbmodel/io/files.py docstring), through the CLI.

Each test is a regression test of a failure a hostile tester found: a full disk, a kill mid-write,
an --overwrite that mixed old and new files, a directory in place of an output file found only
after the analysis, two concurrent runs into one folder, leftovers of killed runs, tracebacks.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from test_cli import (
    DEMO,
    DEMO_ROWS,
    RESULT_FILES,
    assert_complete_results,
    assert_no_traceback,
    populate_old_results,
    read_result,
    rows,
    run,
    signalled_run,
    snapshot,
    write_trial,
)

import limbmodel.io.atomic as atomic_module
import limbmodel.io.files as files_module
import limbmodel.pipeline as pipeline_module
from limbmodel.errors import OutputBusyError
from limbmodel.io.files import ResultSet, is_result_file
from limbmodel.report.plots import FIGURE_FILES


def beside(out: Path) -> list[str]:
    """Entries next to ``out`` that limbmodel made (lock, staging, ready, old directories)."""
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


def _enospc_on_tmp(n: int, monkeypatch) -> None:
    """os.open of the n-th temporary result file fails with ENOSPC, as on a full disk."""
    real_open, calls = os.open, []

    def full_disk(path, flags, *a, **k):
        if str(path).endswith(".tmp"):
            calls.append(path)
            if len(calls) >= n:
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real_open(path, flags, *a, **k)

    monkeypatch.setattr(atomic_module.os, "open", full_disk)


def test_disk_full_simulated_keeps_old_set_then_next_run_replaces_it(tmp_path: Path, capsys, monkeypatch) -> None:
    """Regression: a disk filling up exited 2 'nothing written' with the first files left behind."""
    trial = write_trial(tmp_path / "good.csv", rows())
    out = tmp_path / "out"
    before = populate_old_results(out)
    _enospc_on_tmp(3, monkeypatch)
    res = run(["analyze", trial, "--out", out, "--overwrite", "--quiet"], capsys)
    monkeypatch.undo()
    assert res.code == 3, res
    assert_no_traceback(res.err)
    assert "forces_multi_actuator.csv" in res.err and "No space left" in res.err
    assert snapshot(out) == before
    assert beside(out) == []
    res = run(["analyze", trial, "--out", out, "--overwrite", "--quiet"], capsys)
    assert res.code == 0, res.err
    after = snapshot(out)
    assert sorted(after) == sorted(before)
    assert after["notes.txt"] == before["notes.txt"] and after[".hidden"] == before[".hidden"]
    assert all(after[n][0] != before[n][0] for n in RESULT_FILES)
    assert beside(out) == []


@contextlib.contextmanager
def small_tmpfs(where: Path, size: str):
    """A tmpfs of ``size`` mounted at ``where`` (root only); skips the test if it cannot be mounted."""
    where.mkdir()
    mount = shutil.which("mount")
    if mount is None or os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root and mount(8)")
    p = subprocess.run([mount, "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {p.stderr.decode().strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def test_disk_full_on_a_real_small_tmpfs(tmp_path: Path, capsys) -> None:
    """A real ENOSPC: the demo trial's three CSVs (~0.9 MB) do not fit in 400 KB beside an old set."""
    with small_tmpfs(tmp_path / "disk", "400k") as disk:
        out = disk / "out"
        before = populate_old_results(out)
        res = run(["analyze", DEMO, "--out", out, "--overwrite", "--quiet"], capsys)
        assert res.code == 3, res
        assert_no_traceback(res.err)
        assert "No space left on device" in res.err and len(res.err_lines) == 1
        assert snapshot(out) == before
        assert beside(out) == []
        subprocess.run(["mount", "-o", "remount,size=8m", str(disk)], check=True)
        res = run(["analyze", DEMO, "--out", out, "--overwrite", "--quiet"], capsys)
        assert res.code == 1, res.err  # the demo trial crosses a three-actuator singularity
        assert all(len(read_result(out / n)[1]) == DEMO_ROWS for n in RESULT_FILES)
        assert snapshot(out)["notes.txt"] == before["notes.txt"]
        assert beside(out) == []


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.parametrize("sig", ["SIGKILL", "SIGTERM"])
def test_killed_mid_write_keeps_old_set_and_next_run_cleans_up(sig: str, tmp_path: Path, capsys) -> None:
    """Regression: SIGTERM/SIGKILL mid-write left a partial `.…csv.<hex>.tmp` that was never removed."""
    trial = write_trial(tmp_path / "good.csv", rows())
    out = tmp_path / "out"
    before = populate_old_results(out)
    p = signalled_run(sig, "fsync:2", ["analyze", trial, "--out", out, "--overwrite", "--quiet"])
    assert p.returncode == (-signal.SIGKILL if sig == "SIGKILL" else 128 + signal.SIGTERM), p.stderr
    assert snapshot(out) == before
    if sig == "SIGKILL":  # its staging directory, holding a temporary file, and its lock file stay
        stages = [n for n in beside(out) if "limbmodel-stage" in n]
        assert len(stages) == 1
        assert any(n.endswith(".tmp") for n in os.listdir(tmp_path / stages[0]))
    else:
        assert beside(out) == []
    res = run(["analyze", trial, "--out", out, "--overwrite", "--quiet"], capsys)
    assert res.code == 0, res.err
    assert ("removed 1 leftovers" in res.err) == (sig == "SIGKILL")
    assert beside(out) == []
    assert sorted(snapshot(out)) == sorted(before)
    assert not [n for n in os.listdir(out) if n.endswith(".tmp")]


def test_stray_temporary_file_in_out_is_removed(tmp_path: Path, capsys) -> None:
    """A temporary file an older version left inside --out is removed by the next run."""
    out = tmp_path / "out"
    before = populate_old_results(out)
    (out / ".displacement.csv.0123456789ab.tmp").write_text("partial")
    res = run(["analyze", write_trial(tmp_path / "good.csv", rows()), "--out", out, "--overwrite", "--quiet"], capsys)
    assert res.code == 0, res.err
    assert sorted(snapshot(out)) == sorted(before)


def test_overwrite_replaces_the_whole_set(tmp_path: Path, capsys) -> None:
    """Regression: --overwrite left new displacement.csv beside old force files (and old figures)."""
    out = tmp_path / "out"
    out.mkdir()
    old_results = ["forces_three_actuator_k1.5.csv", "forces_multi_actuator_k2.csv", "report.md", *FIGURE_FILES]
    for name in [*RESULT_FILES, *old_results]:
        (out / name).write_text("old\n")
    (out / "notes.txt").write_text("mine\n")
    (out / "sub").mkdir()
    (out / "sub" / "data.bin").write_bytes(b"\x00\x01")
    os.symlink("notes.txt", out / "link")
    res = run(["analyze", write_trial(tmp_path / "good.csv", rows()), "--out", out, "--overwrite", "--quiet"], capsys)
    assert res.code == 0, res.err
    assert sorted(os.listdir(out)) == sorted([*RESULT_FILES, "run.json", "notes.txt", "sub", "link"])
    assert (out / "notes.txt").read_text() == "mine\n" and (out / "sub" / "data.bin").read_bytes() == b"\x00\x01"
    assert os.readlink(out / "link") == "notes.txt"
    assert_complete_results(out, 12)
    assert beside(out) == []


def test_old_results_of_another_run_need_overwrite(tmp_path: Path, capsys) -> None:
    """Old figures are part of the old set: dropping them without --overwrite would lose them."""
    out = tmp_path / "out"
    out.mkdir()
    (out / FIGURE_FILES[0]).write_text("old\n")
    before = snapshot(out)
    res = run(["analyze", write_trial(tmp_path / "good.csv", rows()), "--out", out, "--quiet"], capsys)
    assert res.code == 2 and FIGURE_FILES[0] in res.err and "--overwrite" in res.err
    assert snapshot(out) == before


def test_every_written_name_is_a_result_name() -> None:
    from limbmodel.report.markdown import planned_report_files

    names = [*files_module.planned_files((1.0, 1.5, 2.0, 0.25, 1e-3)), *planned_report_files((1.0,), True)]
    assert all(is_result_file(n) for n in names), [n for n in names if not is_result_file(n)]
    assert not any(is_result_file(n) for n in ("notes.txt", "fig1_mine.png", "displacement.csv.bak", "trial.csv"))


def test_directory_in_place_of_an_output_file_fails_before_any_work(tmp_path: Path, capsys, monkeypatch) -> None:
    """Regression: a directory named forces_multi_actuator.csv was found only after the whole analysis."""

    def no_analysis(*a, **k):
        raise AssertionError("the analysis ran before the outputs were checked")

    monkeypatch.setattr(pipeline_module, "analyze", no_analysis)
    out = tmp_path / "out"
    out.mkdir()
    (out / "forces_multi_actuator.csv").mkdir()
    before = snapshot(out)
    res = run(["analyze", write_trial(tmp_path / "good.csv", rows()), "--out", out, "--overwrite"], capsys)
    assert res.code == 3, res
    assert "forces_multi_actuator.csv" in res.err and "directory" in res.err
    assert snapshot(out) == before and beside(out) == []


HOLD_LOCK = """
import sys
from limbmodel.io.files import ResultSet
with ResultSet(sys.argv[1], [], overwrite=True):
    print("locked", flush=True)
    sys.stdin.readline()
"""


def test_two_concurrent_runs_one_writes_the_other_exits_2(tmp_path: Path, capsys) -> None:
    """Regression: two runs into one --out both succeeded, the later silently replacing the earlier.

    A subprocess holds the lock as a running analysis does; the test waits for its 'locked' line.
    """
    trial = write_trial(tmp_path / "good.csv", rows())
    out = tmp_path / "out"
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        res = run(["analyze", trial, "--out", out, "--quiet"], capsys)
        assert res.code == 2, res
        assert_no_traceback(res.err)
        assert "another limbmodel run is writing into" in res.err and len(res.err_lines) == 1
        assert not out.exists()
    finally:
        holder.communicate("\n", timeout=60)
    assert holder.returncode == 0
    res = run(["analyze", trial, "--out", out, "--quiet"], capsys)
    assert res.code == 0, res.err
    assert_complete_results(out, 12)
    assert beside(out) == []


def test_lock_in_the_same_process_is_exclusive(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with ResultSet(out, [], overwrite=False), pytest.raises(OutputBusyError, match="another limbmodel run"):
        ResultSet(out, [], overwrite=False).__enter__()
    with ResultSet(out, [], overwrite=False):  # released on exit
        pass


def test_fallback_swap_without_rename_exchange(tmp_path: Path, capsys, monkeypatch) -> None:
    """Where RENAME_EXCHANGE is missing, the two-rename swap keeps user files and leaves no leftover."""
    monkeypatch.setattr(files_module, "_renameat2", lambda *a: False)
    out = tmp_path / "out"
    before = populate_old_results(out)
    res = run(["analyze", write_trial(tmp_path / "good.csv", rows()), "--out", out, "--overwrite", "--quiet"], capsys)
    assert res.code == 0, res.err
    after = snapshot(out)
    assert after["notes.txt"] == before["notes.txt"] and after[".hidden"] == before[".hidden"]
    assert all(after[n][0] != before[n][0] for n in RESULT_FILES)
    assert beside(out) == []


@pytest.mark.parametrize("kind", ["ready", "old"])
def test_a_killed_fallback_swap_is_rolled_forward_or_back(kind: str, tmp_path: Path) -> None:
    """Killed between the fallback's two renames, ``out`` is missing: the next run restores it first.

    A ready set counts only with its completion marker (docs/output-folders.md); the marker does not stay.
    """
    out = tmp_path / "out"
    left = tmp_path / f".out.limbmodel-{kind}-123-abcd0123"
    left.mkdir()
    (left / "displacement.csv").write_text(f"{kind}\n")
    if kind == "ready":
        (left / files_module.COMPLETE_MARKER).write_text("")
    with ResultSet(out, [], overwrite=True) as rs:
        assert rs.cleaned == []
    assert (out / "displacement.csv").read_text() == f"{kind}\n"
    assert os.listdir(out) == ["displacement.csv"]
    assert beside(out) == []


def test_internal_error_exits_4_with_one_line(tmp_path: Path, capsys, monkeypatch) -> None:
    """Regression: an unexpected exception exited 1 (the 'frames flagged' code) with a traceback."""

    def crash(*a, **k):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(pipeline_module, "analyze", crash)
    trial = write_trial(tmp_path / "good.csv", rows())
    out = tmp_path / "out"
    before = populate_old_results(out)
    res = run(["analyze", trial, "--out", out, "--overwrite"], capsys)
    assert res.code == 4
    assert_no_traceback(res.err)
    assert res.err_lines == [
        "limbmodel: internal error: RuntimeError: solver exploded; run again with --debug for the traceback"
    ]
    assert snapshot(out) == before and beside(out) == []
    res = run(["analyze", trial, "--out", out, "--overwrite", "--debug"], capsys)
    assert res.code == 4 and "Traceback" in res.err and 'raise RuntimeError("solver exploded")' in res.err


@pytest.mark.parametrize("s1", ["1e200", "1e-160"])
def test_huge_or_tiny_s1_is_bad_input_not_a_traceback(tmp_path: Path, capsys, s1: str) -> None:
    """Regression: `--s1 1e200` raised OverflowError with a traceback and exit 1; now exit 2, one line."""
    res = run(["analyze", write_trial(tmp_path / "good.csv", rows()), "--out", tmp_path / "o", "--s1", s1], capsys)
    assert_no_traceback(res.err)
    assert res.code == 2, res
    assert len(res.err_lines) == 1 and "s1²·w1" in res.err_lines[0] and "paper's s1 is 0.01 m" in res.err_lines[0]
    assert not (tmp_path / "o").exists()


def test_out_is_the_working_directory_is_updated_in_place(tmp_path: Path, capsys, monkeypatch) -> None:
    """`--out .`: the folder is not swapped away from under the process (same inode), files replaced in it."""
    trial = write_trial(tmp_path / "good.csv", rows())
    out = tmp_path / "out"
    before = populate_old_results(out)
    (out / "report.md").write_text("old report\n")  # an old result file that the new set does not have
    inode = out.stat().st_ino
    monkeypatch.chdir(out)
    res = run(["analyze", trial, "--out", ".", "--overwrite", "--quiet"], capsys)
    assert res.code == 0, res.err
    assert out.stat().st_ino == inode
    after = snapshot(out)
    assert sorted(after) == sorted(before)
    assert after["notes.txt"] == before["notes.txt"] and after[".hidden"] == before[".hidden"]
    assert all(len(read_result(out / n)[1]) == 12 for n in RESULT_FILES)
    assert beside(out) == []


def test_swapped_out_keeps_its_mode(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    populate_old_results(out)
    out.chmod(0o750)
    res = run(["analyze", write_trial(tmp_path / "good.csv", rows()), "--out", out, "--overwrite", "--quiet"], capsys)
    assert res.code == 0, res.err
    assert out.stat().st_mode & 0o7777 == 0o750
