"""Output folders under hostile use (issue 20, items 4-12 and two misleading messages).

Each test reproduces a case as the issue reports it: load scales that collided in the file
names, an ``analyze`` into a running batch's root, trial names that escape ``--out`` or look like
staging folders, a filesystem mounted inside ``--out``, ``--out`` as a symlink, a read-only
``--out``, a SIGKILL at each step of the commit followed by ``rm -rf`` of the result folder, a
SIGTERM during the commit, and a writable ``--out`` in a read-only parent. Races are ordered by
hooks (the batch's ``interrupt`` callback, ``LIMBMODEL_TEST_KILL_AT``, a subprocess holding a
lock), never by timing.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_cli import (
    RESULT_FILES,
    assert_no_traceback,
    populate_old_results,
    read_result,
    rows,
    run,
    snapshot,
    write_trial,
)

import limbmodel.io.files as files_module
from limbmodel.batch import run_batch
from limbmodel.cli import main
from limbmodel.errors import InvalidParameterError
from limbmodel.io.files import COMPLETE_MARKER, TEST_KILL_HOOK, ResultSet, is_result_file, planned_files

N_ROWS = 12
SET = sorted([*RESULT_FILES, "run.json"])


def beside(out: Path) -> list[str]:
    """Entries next to ``out`` that limbmodel made (lock, staging, ready, old, trash directories)."""
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


def assert_new_set(out: Path, scales_files: tuple[str, ...] = RESULT_FILES) -> None:
    """``out`` holds a complete new result set: every CSV whole, run.json listing exactly what is there."""
    record = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert sorted(record["files"]) == sorted([*scales_files, "run.json"])
    for name in scales_files:
        assert len(read_result(out / name)[1]) == N_ROWS, name
    assert COMPLETE_MARKER not in os.listdir(out)


def trial(tmp_path: Path, name: str = "good.csv") -> Path:
    return write_trial(tmp_path / name, rows(N_ROWS))


# ------------------------------------------------------------------- 4: load scales in the file names


@pytest.mark.parametrize(
    ("k", "tag"),
    [(1.0, ""), (1, ""), (1.5, "_k1.5"), (2.0, "_k2"), (1.5000001, "_k1.5000001"), (1.0000001, "_k1.0000001"),
     (0.25, "_k0.25"), (1e-5, "_k1e-05"), (0.0, "_k0"), (-0.0, "_k0"), (np.float64(1.5), "_k1.5"), (1e300, "_k1e+300")],
)  # fmt: skip
def test_load_scale_tags_are_today_s_names_and_exact(k: float, tag: str) -> None:
    assert files_module._scale_tag(k) == tag
    assert is_result_file(f"forces_three_actuator{tag}.csv")


def test_load_scale_tags_read_back_as_the_same_scale() -> None:
    """The shortest decimal that round-trips: distinct k never share a name, and the name gives k back."""
    ks = np.concatenate([np.random.default_rng(3).uniform(0, 10, 2000), np.nextafter(1.5, [0, 3]), [1e-300, 7e22]])
    tags = [files_module._scale_tag(k) for k in ks]
    assert all(float(t.removeprefix("_k")) == k for t, k in zip(tags, ks, strict=True))
    assert len(set(tags)) == len(ks)


def test_two_load_scales_with_one_name_are_refused() -> None:
    with pytest.raises(InvalidParameterError, match=r"1\.5, 1\.5 would share .*_k1\.5\.csv"):
        planned_files([1.5, 1.0, 1.5])


@pytest.mark.parametrize(("scales", "suffixes"), [("1.5,1.5000001", ("_k1.5", "_k1.5000001")),
                                                  ("1,1.0000001", ("", "_k1.0000001"))])  # fmt: skip
def test_close_load_scales_write_distinct_files(scales: str, suffixes: tuple[str, str], tmp_path: Path, capsys) -> None:
    """Regression: `--load-scale 1.5,1.5000001` said 'wrote 6 files' but 4 existed; `1,1.0000001` wrote `_k1`."""
    out = tmp_path / "o"
    res = run(["analyze", trial(tmp_path), "--out", out, "--load-scale", scales], capsys)
    assert res.code == 0, res.err
    names = ["displacement.csv"] + [f"forces_{a}_actuator{s}.csv" for a in ("three", "multi") for s in suffixes]
    assert f"wrote {len(names) + 1} files" in res.err
    ks = [files_module.scale_text(float(k)) for k in scales.split(",")]
    assert all(f"three-actuator k={k}: 12/12 frames ok" in res.err for k in ks), res.err  # the summary tells them apart
    assert sorted(os.listdir(out)) == sorted([*names, "run.json"])
    assert_new_set(out, tuple(names))
    record = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert len(record["files"]) == len(set(record["files"])) == len(names) + 1
    a, b = (read_result(out / f"forces_three_actuator{s}.csv")[1] for s in suffixes)
    assert any(ra["F32x_N"] != rb["F32x_N"] for ra, rb in zip(a, b, strict=True))  # each file holds its own k


# ------------------------------------------------------------------- 5: analyze into a running batch's root


def batch_trials(tmp_path: Path, names=("a.csv", "b.csv")) -> list[Path]:
    folder = tmp_path / "trials"
    folder.mkdir(exist_ok=True)
    return [write_trial(folder / n, rows(N_ROWS, start=i)) for i, n in enumerate(names)]


def test_analyze_into_a_running_batch_root_is_refused_and_the_batch_loses_nothing(tmp_path: Path, capsys) -> None:
    """Regression: `analyze --out R` during `batch --out R` swapped R: trial folders kept the previous sets.

    The batch's interrupt callback (called between its steps, with its locks held) runs the
    competing commands in this process: into the root, into a trial folder, and into the folder
    holding the root. Each must exit 2 and change nothing; the batch must then write every trial.
    """
    trials = batch_trials(tmp_path)
    root = tmp_path / "R"
    assert run_batch(trials, root, jobs=1).exit_code == 0  # the previous run's sets
    small = trial(tmp_path, "small.csv")
    codes: list[tuple[int, str]] = []

    def competitor() -> None:
        if len(codes) < 3:
            for out in (root, root / "a", tmp_path):
                capsys.readouterr()
                code = main(["analyze", str(small), "--out", str(out), "--overwrite", "--quiet"])
                codes.append((code, capsys.readouterr().err))

    report = run_batch(trials, root, jobs=1, overwrite=True, analysis={"load_scales": (1.0, 2.0)}, interrupt=competitor)
    assert report.exit_code == 0, report.describe()
    assert [c for c, _ in codes] == [2, 2, 2], codes
    assert all("another limbmodel run is writing into" in err for _, err in codes), codes
    assert all(len(err.strip().splitlines()) == 1 for _, err in codes), codes
    for stem in ("a", "b"):  # the new set (k = 1 and 2) in every trial folder
        names = ["displacement.csv", *planned_files((1.0, 2.0))[1:]]
        assert sorted(os.listdir(root / stem)) == sorted([*names, "run.json"])
        assert_new_set(root / stem, tuple(names))
    assert not [n for d in (root, tmp_path) for n in os.listdir(d) if is_result_file(n)]
    assert beside(root) == [] and beside(root / "a") == []


HOLD_LOCK = """
import sys
from limbmodel.io.files import ResultSet
with ResultSet(sys.argv[1], [], overwrite=True):
    print("locked", flush=True)
    sys.stdin.readline()
"""


@contextlib.contextmanager
def lock_held_by_another_process(out: Path):
    """A subprocess holding ``out``'s lock, as a running analysis does (waits for its 'locked' line)."""
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        yield
    finally:
        holder.communicate("\n", timeout=60)
    assert holder.returncode == 0


def test_batch_into_a_root_that_an_analyze_writes_is_refused(tmp_path: Path, capsys) -> None:
    trials = batch_trials(tmp_path)
    root = tmp_path / "R"
    with lock_held_by_another_process(root):
        res = run(["batch", *trials, "--out", root, "--quiet"], capsys)
    assert res.code == 2, res
    assert_no_traceback(res.err)
    assert "another limbmodel run is writing into" in res.err
    assert not (root / "a").exists()


def test_analyze_into_a_folder_holding_a_busy_trial_folder_is_refused(tmp_path: Path, capsys) -> None:
    """An analyze into R would swap R/a away from under the run writing into R/a."""
    root = tmp_path / "R"
    before = populate_old_results(root)
    with lock_held_by_another_process(root / "a"):
        res = run(["analyze", trial(tmp_path), "--out", root, "--overwrite", "--quiet"], capsys)
    assert res.code == 2, res
    assert f"'{root / 'a'}'" in res.err
    assert snapshot(root) == before


def test_stale_lock_files_of_killed_runs_do_not_block(tmp_path: Path, capsys) -> None:
    """A lock file is only a lock while a run holds it: a killed run's files (beside, inside, above) are taken over."""
    root = tmp_path / "R"
    (root / "a").mkdir(parents=True)
    for stale in (tmp_path / ".R.limbmodel-lock", root / ".a.limbmodel-lock", root / "a" / ".x.limbmodel-lock"):
        stale.write_text("")
    good = trial(tmp_path)
    for out in (root, root / "a"):
        res = run(["analyze", good, "--out", out, "--overwrite", "--quiet"], capsys)
        assert res.code == 0, res.err
        assert_new_set(out)


def test_an_entry_removed_while_the_set_is_linked_is_skipped(tmp_path: Path) -> None:
    """Regression: an entry of --out deleted during the commit's linking made the run fail ('No such file')."""
    (tmp_path / "dst").mkdir()
    dev = os.stat(tmp_path).st_dev
    files_module._link_tree(tmp_path / "gone", tmp_path / "dst" / "gone", dev)
    assert os.listdir(tmp_path / "dst") == []


# ------------------------------------------------------------------- 6, 7, 11: trial names that are not folder names


def test_trial_stems_dot_dotdot_and_staging_like_stay_inside_out(tmp_path: Path, capsys) -> None:
    """Regression: `...csv` (stem '..') swapped --out's parent, `..csv` (stem '.') wrote into --out itself,
    and `.tr0.limbmodel-stage-1.csv` had its folder deleted when `tr0` was written."""
    work = tmp_path / "work"
    work.mkdir()
    (work / "report.md").write_text("my report\n")
    (work / "displacement.csv").write_text("my data\n")
    names = ("...csv", "..csv", ".tr0.limbmodel-stage-1.csv", ".tr0.limbmodel-stage-123-abcdef01.csv",
             "summary.csv.csv", ".hidden.csv", "tr0.csv")  # fmt: skip
    trials = batch_trials(tmp_path, names)
    root = work / "R"
    parent_before = snapshot(work)
    res = run(["batch", *trials, "--out", root, "--jobs", "1", "--quiet"], capsys)
    assert res.code == 0, res.err
    assert {n: v[0] for n, v in snapshot(work).items() if n != "R"} == {
        n: v[0] for n, v in parent_before.items() if n != "R"
    }
    folders = ["_..", "_.", "_.tr0.limbmodel-stage-1", "_.tr0.limbmodel-stage-123-abcdef01", "_summary.csv",
               "_.hidden", "tr0"]  # fmt: skip
    assert sorted(os.listdir(root)) == sorted([*folders, "summary.csv"])
    for folder in folders:
        assert_new_set(root / folder)
    assert "cannot be a folder name" in res.err
    res = run(["batch", *trials, "--out", root, "--jobs", "1", "--overwrite", "--quiet"], capsys)  # again, over them
    assert res.code == 0, res.err
    assert sorted(os.listdir(root)) == sorted([*folders, "summary.csv"])


def test_a_user_folder_named_like_a_staging_folder_is_not_a_leftover(tmp_path: Path, capsys) -> None:
    """Only limbmodel's exact names (a run id of pid and 8 hex digits) count as leftovers."""
    out = tmp_path / "tr0"
    for name in (".tr0.limbmodel-stage-1", ".tr0.limbmodel-ready-x", ".tr0.limbmodel-old-1-abc"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "keep.txt").write_text("mine\n")
    res = run(["analyze", trial(tmp_path), "--out", out, "--quiet"], capsys)
    assert res.code == 0, res.err
    assert "leftover" not in res.err
    assert all((tmp_path / n / "keep.txt").is_file() for n in (".tr0.limbmodel-stage-1", ".tr0.limbmodel-ready-x"))


# ------------------------------------------------------------------- 8: a filesystem mounted inside --out


@contextlib.contextmanager
def bind_mount(source: Path, where: Path):
    """``source`` bind-mounted at ``where`` (root only; the same filesystem, so os.path.ismount misses it)."""
    mount = shutil.which("mount")
    if mount is None or os.geteuid() != 0:
        pytest.skip("a bind mount needs root and mount(8)")
    where.mkdir(exist_ok=True)
    p = subprocess.run([mount, "--bind", str(source), str(where)], capture_output=True)
    if p.returncode != 0:
        pytest.skip(f"cannot bind-mount here: {p.stderr.decode().strip()}")
    try:
        yield where
    finally:  # wherever the mount ended up (a swap that moved it would be the bug)
        for point in sorted(files_module._mount_points(), reverse=True):
            if point.startswith(f"{source.parent}{os.sep}"):
                subprocess.run(["umount", "-l", point], check=False)


def test_a_mount_inside_out_is_refused_and_never_emptied(tmp_path: Path, capsys) -> None:
    """Regression: `_link_tree` copied a mounted filesystem across, then the old set's rmtree emptied it."""
    disk = tmp_path / "disk"
    disk.mkdir()
    (disk / "precious.bin").write_bytes(b"\x00" * 100)
    out = tmp_path / "out"
    before = populate_old_results(out)
    with bind_mount(disk, out / "mnt"):
        res = run(["analyze", trial(tmp_path), "--out", out, "--overwrite", "--quiet"], capsys)
        assert res.code == 3, res
        assert_no_traceback(res.err)
        assert "mount point" in res.err and str(out / "mnt") in res.err and len(res.err_lines) == 1
        assert (out / "mnt" / "precious.bin").read_bytes() == b"\x00" * 100
        assert {n: v for n, v in snapshot(out).items() if n != "mnt"} == before
        assert beside(out) == []


def test_a_leftover_holding_a_mount_is_not_emptied_nor_reported_removed(tmp_path: Path, capsys) -> None:
    disk = tmp_path / "disk"
    disk.mkdir()
    (disk / "precious.bin").write_bytes(b"\x01" * 10)
    out = tmp_path / "out"
    populate_old_results(out)
    left = tmp_path / ".out.limbmodel-old-1-0123abcd"  # a killed fallback swap's old set
    left.mkdir()
    (left / "displacement.csv").write_text("old\n")
    with bind_mount(disk, left / "mnt"):
        res = run(["analyze", trial(tmp_path), "--out", out, "--overwrite", "--quiet"], capsys)
        assert res.code == 0, res.err
        assert "leftover" not in res.err  # it could not be removed: not said to be
        assert (left / "mnt" / "precious.bin").read_bytes() == b"\x01" * 10
    assert_new_set(out)


# ------------------------------------------------------------------- 9: --out as a symlink


def test_out_as_a_symlink_replaces_the_target_and_keeps_the_link(tmp_path: Path, capsys) -> None:
    """Regression: the symlink was replaced by a real directory and its target kept the old results."""
    target = tmp_path / "real"
    before = populate_old_results(target)
    link = tmp_path / "link"
    link.symlink_to("real")
    res = run(["analyze", trial(tmp_path), "--out", link, "--overwrite", "--quiet"], capsys)
    assert res.code == 0, res.err
    assert link.is_symlink() and os.readlink(link) == "real"
    assert_new_set(target)
    after = snapshot(target)
    assert sorted(after) == sorted(before) and after["notes.txt"][0] == before["notes.txt"][0]
    assert beside(target) == [] and beside(link) == []


def test_out_through_a_symlink_shares_the_target_s_lock(tmp_path: Path, capsys) -> None:
    target = tmp_path / "real"
    target.mkdir()
    (tmp_path / "link").symlink_to("real")
    with lock_held_by_another_process(target):
        res = run(["analyze", trial(tmp_path), "--out", tmp_path / "link", "--quiet"], capsys)
    assert res.code == 2 and "another limbmodel run" in res.err, res


def test_out_as_a_symlink_loop_is_an_output_error(tmp_path: Path, capsys) -> None:
    (tmp_path / "loop").symlink_to("loop")
    res = run(["analyze", trial(tmp_path), "--out", tmp_path / "loop", "--quiet"], capsys)
    assert res.code == 3, res
    assert_no_traceback(res.err)
    assert "symbolic link that does not resolve" in res.err and len(res.err_lines) == 1


# ------------------------------------------------------------------- 10: a read-only --out


def test_read_only_out_is_refused_even_as_root(tmp_path: Path, capsys) -> None:
    """Regression: a `chmod 555` folder was replaced anyway, left an undeletable ready copy, and each later run
    printed 'removed 1 leftover' although nothing was removed."""
    out = tmp_path / "res"
    before = populate_old_results(out)
    out.chmod(0o555)
    try:
        for _ in range(2):
            res = run(["analyze", trial(tmp_path), "--out", out, "--overwrite", "--quiet"], capsys)
            assert res.code == 3, res
            assert_no_traceback(res.err)
            assert "read-only (mode 555)" in res.err and "previous results untouched" in res.err
            assert "leftover" not in res.err and len(res.err_lines) == 1
            assert snapshot(out) == before
            assert beside(out) == []
    finally:
        out.chmod(0o755)


def test_writable_out_in_a_read_only_parent_names_the_parent(tmp_path: Path, capsys) -> None:
    """Regression: the message said '…/out' could not be written, though the parent (where staging goes) refused."""
    parent = tmp_path / "parent"
    out = parent / "out"
    parent.mkdir()
    before = populate_old_results(out)
    parent.chmod(0o555)
    try:
        res = run(["analyze", trial(tmp_path), "--out", out, "--overwrite", "--quiet"], capsys)
    finally:
        parent.chmod(0o755)
    assert res.code == 3, res
    assert_no_traceback(res.err)
    assert f"its parent folder '{parent}'" in res.err and "not writable" in res.err and "mode 555" in res.err
    assert snapshot(out) == before and sorted(os.listdir(parent)) == ["out"]


def test_a_read_only_folder_inside_out_is_carried_over(tmp_path: Path, capsys) -> None:
    """A user's read-only sub-folder is copied with its mode after its entries are linked into it."""
    out = tmp_path / "out"
    populate_old_results(out)
    (out / "frozen").mkdir()
    (out / "frozen" / "data.txt").write_text("mine\n")
    (out / "frozen").chmod(0o555)
    try:
        res = run(["analyze", trial(tmp_path), "--out", out, "--overwrite", "--quiet"], capsys)
        assert res.code == 0, res.err
        assert (out / "frozen" / "data.txt").read_text() == "mine\n"
        assert (out / "frozen").stat().st_mode & 0o7777 == 0o555
        assert beside(out) == []
    finally:
        (out / "frozen").chmod(0o755)


# ------------------------------------------------------------------- 12: a kill at each step of the commit

KILLED_RUN = "import sys; from limbmodel.cli import main; sys.exit(main(sys.argv[1:]))"


@pytest.mark.parametrize("step", ["staged", "ready", "swapped", "trash"])
@pytest.mark.parametrize("then", ["rm -rf", "rerun"])
def test_sigkill_at_each_commit_step_then_rm_leaves_a_complete_set(step: str, then: str, tmp_path: Path, capsys):
    """Regression: SIGKILL at the instant the `-ready-` folder appeared (the new set in place), `rm -rf resu`, and
    `analyze` again: recovery restored the half-deleted old set (only forces_multi_actuator.csv).

    The kill comes from the hook LIMBMODEL_TEST_KILL_AT; the old set left beside ``resu`` is then
    half-deleted by hand, as the killed removal would have left it.
    """
    good = trial(tmp_path)
    out = tmp_path / "resu"
    populate_old_results(out)
    env = {**os.environ, TEST_KILL_HOOK: step}
    argv = ["analyze", str(good), "--out", str(out), "--overwrite", "--quiet"]
    p = subprocess.run([sys.executable, "-c", KILLED_RUN, *argv], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == -signal.SIGKILL, p.stderr
    left = [tmp_path / n for n in beside(out) if "limbmodel-lock" not in n]
    assert len(left) == 1, beside(out)
    if step in ("swapped", "trash"):  # the leftover holds the old set: remove part of it, as a killed rmtree does
        assert (left[0] / "displacement.csv").read_text() == "old displacement.csv\n"
        for name in ("displacement.csv", "forces_three_actuator.csv", "run.json"):
            (left[0] / name).unlink()
    if then == "rm -rf":
        shutil.rmtree(out)
        res = run(["analyze", good, "--out", out, "--quiet"], capsys)
        # a killed ready set is complete (its marker is there) and comes back; nothing else does
        assert res.code == (2 if step == "ready" else 0), res.err
    else:
        res = run(["analyze", good, "--out", out, "--overwrite", "--quiet"], capsys)
        assert res.code == 0, res.err
    assert sorted(n for n in os.listdir(out) if is_result_file(n)) == SET
    assert_new_set(out)
    assert beside(out) == []


# ------------------------------------------------------------------- signals during and just after the commit

SIGNAL_IN_COMMIT = """
import os, signal, sys
import limbmodel.io.files as f
n = int(sys.argv[1])
real = f.ResultSet.commit
def commit(self):
    paths = real(self)
    for _ in range(n):
        os.kill(os.getpid(), signal.SIGTERM)
    return paths
f.ResultSet.commit = commit
from limbmodel.cli import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("signals", [1, 2])
def test_sigterm_just_after_the_commit_says_the_new_set_is_in_place(signals: int, tmp_path: Path) -> None:
    """Regression: SIGTERM just after the commit exited 143 'previous results untouched' with the new set in place.

    One signal: acted on after the commit, which finished, so the run ends as it would have (0)
    and says the new results are in place. A second signal interrupts at once (143) and says the same.
    """
    out = tmp_path / "out"
    populate_old_results(out)
    argv = ["analyze", str(trial(tmp_path)), "--out", str(out), "--overwrite"]
    p = subprocess.run([sys.executable, "-c", SIGNAL_IN_COMMIT, str(signals), *argv], capture_output=True, text=True,
                       timeout=300)  # fmt: skip
    assert p.returncode == (0 if signals == 1 else 128 + signal.SIGTERM), p.stderr
    assert "previous results untouched" not in p.stderr
    assert "SIGTERM" in p.stderr and "the new results are in" in p.stderr
    assert_no_traceback(p.stderr)
    assert_new_set(out)
    assert beside(out) == []


def test_batch_interrupted_after_a_trial_s_commit_says_that_folder_is_new(tmp_path: Path, capsys, monkeypatch) -> None:
    """Regression: SIGTERM just after a trial folder's commit said 'previous results untouched'."""
    import limbmodel.batch.runner as runner_module

    trials = batch_trials(tmp_path)
    root = tmp_path / "R"
    write = runner_module._TrialWriter.write

    def write_then_sigterm(self, planned, outcome):
        row = write(self, planned, outcome)
        os.kill(os.getpid(), signal.SIGTERM)  # acted on at the batch's next check
        return row

    monkeypatch.setattr(runner_module._TrialWriter, "write", write_then_sigterm)
    res = run(["batch", *trials, "--out", root, "--quiet", "--jobs", "1"], capsys)
    assert res.code == 128 + signal.SIGTERM, res
    assert "previous results untouched" not in res.err
    assert "1 trial folders written before it stay (complete): a" in res.err
    assert_new_set(root / "a")
    assert not (root / "summary.csv").exists()


def test_result_set_commit_reports_committed(tmp_path: Path) -> None:
    with ResultSet(tmp_path / "o", [], overwrite=False) as rs:
        assert not rs.committed
        rs.commit()
        assert rs.committed
    assert os.listdir(tmp_path / "o") == []
