"""limbmodel batch / run_batch (limbmodel/batch/): many trials, each in its own result folder, and summary.csv.

Every batch output is compared byte for byte with a single ``analyze`` run of the same trial.
Workers are killed deterministically through the test hook of limbmodel/batch/worker.py
(``LIMBMODEL_TEST_WORKER_EXIT``), never by timing.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_cli import COL, rows, run, snapshot, write_trial

import limbmodel.batch.runner as runner_module
from limbmodel.batch import TRIAL_STATES, folder_names, run_batch
from limbmodel.batch.progress import TrialProgress
from limbmodel.batch.worker import TEST_EXIT_HOOK
from limbmodel.cli import get_argument_parser
from limbmodel.io.run_record import options_record

N = 24  # rows per trial: small, so a batch takes well under a second per trial


def make_trials(tmp: Path, names: dict[str, int]) -> list[Path]:
    """One trial per name (a path relative to ``tmp``), each N demo rows from a different start row."""
    paths = []
    for name, start in names.items():
        path = tmp / name
        path.parent.mkdir(parents=True, exist_ok=True)
        paths.append(write_trial(path, rows(N, start=start)))
    return paths


def csvs(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.csv"))}


def single_run(trial: Path, out: Path, capsys, *options: str) -> dict[str, bytes]:
    """The CSVs of ``limbmodel analyze`` on this trial alone."""
    res = run(["analyze", trial, "--out", out, "--quiet", *options], capsys)
    assert res.code in (0, 1), res.err
    return csvs(out)


def read_summary(out: Path) -> list[dict[str, str]]:
    with (out / "summary.csv").open(encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f))


def hidden_leftovers(out: Path) -> list[str]:
    return [p.name for p in out.iterdir() if p.name.startswith(".")]


# ------------------------------------------------------------------------- a batch against single runs


def test_batch_matches_single_runs_and_reports_each_trial(tmp_path: Path, capsys) -> None:
    good = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300, "sub/a.csv": 600})
    data = rows(N, start=100)
    for r in data[5:8]:
        r[COL["r1x_mm"]] = "900"
    unreachable = write_trial(tmp_path / "far.csv", data)
    bad_rows = rows(N)
    bad_rows[3][COL["Fdy_N"]] = "oops"
    bad = write_trial(tmp_path / "bad.csv", bad_rows)
    trials = [*good, unreachable, bad]
    out = tmp_path / "batch"
    argv = ["batch", *trials, "--out", out, "--jobs", "2", "--s1", "0.02"]
    res = run(argv, capsys)
    assert res.code == 2, res.err  # the worst: bad input
    assert "sub/a.csv is written to folder 'a-2'" in res.err and "Traceback" not in res.err
    assert sorted(p.name for p in out.iterdir()) == ["a", "a-2", "b", "far", "summary.csv"]
    parsed = options_record(get_argument_parser().parse_args([str(a) for a in argv]))
    for trial, folder in zip([*good, unreachable], ["a", "b", "a-2", "far"], strict=True):
        assert csvs(out / folder) == single_run(trial, tmp_path / "single" / folder, capsys, "--s1", "0.02"), folder
        record = json.loads((out / folder / "run.json").read_text(encoding="utf-8"))
        assert record["trial"]["sha256"] == hashlib.sha256(trial.read_bytes()).hexdigest()
        assert record["trial"]["path"] == str(trial) and record["options"] == parsed
        assert record["command_line"] == ["limbmodel", *map(str, argv)]
        assert sorted(p.name for p in (out / folder).iterdir()) == record["files"]
    summary = read_summary(out)
    assert [r["trial"] for r in summary] == [str(t) for t in trials]
    assert [r["folder"] for r in summary] == ["a", "b", "a-2", "far", "bad"]
    assert [r["status"] for r in summary] == ["ok", "ok", "ok", "flagged", "bad_input"]
    assert [r["exit_code"] for r in summary] == ["0", "0", "0", "1", "2"]
    assert [r["frames"] for r in summary] == [str(N)] * 4 + [""]
    assert "row 5, column 'Fdy_N': not a number" in summary[-1]["message"]
    assert summary[3]["displacement_flagged"] == "3" and summary[3]["forces_multi_actuator_ok"] == str(N - 3)
    for r in summary[:4]:
        record = json.loads((out / r["folder"] / "run.json").read_text(encoding="utf-8"))
        for stem, counts in record["results"].items():
            assert (r[f"{stem}_ok"], r[f"{stem}_flagged"]) == (str(counts["ok"]), str(counts["flagged"]))
        assert float(r["wall_s"]) > 0
    assert list(summary[0]) == [
        "trial", "folder", "frames", "status", "exit_code", "displacement_ok", "displacement_flagged",
        "forces_three_actuator_ok", "forces_three_actuator_flagged", "forces_multi_actuator_ok",
        "forces_multi_actuator_flagged", "wall_s", "message",
    ]  # fmt: skip
    assert set(r["status"] for r in summary) <= set(TRIAL_STATES)
    assert hidden_leftovers(out) == []


def test_in_process_and_pool_give_identical_files_and_exit_0(tmp_path: Path, capsys) -> None:
    trials = make_trials(tmp_path, {"x.csv": 0, "y.csv": 400, "z.csv": 800})
    for jobs in ("1", "2"):
        res = run(["batch", *trials, "--out", tmp_path / jobs, "--jobs", jobs, "--quiet"], capsys)
        assert res.code == 0, res.err
    for name in ("x", "y", "z"):
        assert csvs(tmp_path / "1" / name) == csvs(tmp_path / "2" / name) and len(csvs(tmp_path / "1" / name)) == 3


def test_folder_names_are_unique_and_deterministic() -> None:
    names, notes = folder_names(["a/t.csv", "b/t.csv", "t-2.csv", "c/t.csv"])
    assert names == ["t", "t-3", "t-2", "t-4"] and len(notes) == 2
    assert folder_names(["a/t.csv", "b/t.csv", "t-2.csv", "c/t.csv"]) == (names, notes)


def test_subject_reaches_every_trial(tmp_path: Path, capsys) -> None:
    trials = make_trials(tmp_path, {"p.csv": 0, "q.csv": 200})
    subject = tmp_path / "s.toml"
    subject.write_text("mass_kg = 60.0\n", encoding="utf-8")
    out = tmp_path / "out"
    assert run(["batch", *trials, "--out", out, "--subject", subject, "--quiet"], capsys).code == 0
    for t in trials:
        assert csvs(out / t.stem) == single_run(t, tmp_path / "s" / t.stem, capsys, "--subject", str(subject))
        record = json.loads((out / t.stem / "run.json").read_text(encoding="utf-8"))
        assert record["subject"]["sha256"] == hashlib.sha256(subject.read_bytes()).hexdigest()


def test_api_with_parameters_in_python(tmp_path: Path, capsys) -> None:
    import dataclasses

    from limbmodel.model.params import PAPER

    (p,) = make_trials(tmp_path, {"p.csv": 0})
    subject = tmp_path / "s.toml"
    subject.write_text("mass_kg = 60.0\n", encoding="utf-8")
    params = dataclasses.replace(PAPER, operator_mass_kg=60.0)
    report = run_batch([p], tmp_path / "api", analysis={"params": params}, jobs=1)
    assert report.exit_code == 0 and [t.status for t in report.trials] == ["ok"]
    record = json.loads((tmp_path / "api" / "p" / "run.json").read_text(encoding="utf-8"))
    assert record["subject"]["source"] == "parameters" and record["subject"]["body_mass_kg"] == 60.0
    assert csvs(tmp_path / "api" / "p") == single_run(p, tmp_path / "single", capsys, "--subject", str(subject))


def test_bad_options_exit_2_before_any_work(tmp_path: Path, capsys) -> None:
    trials = make_trials(tmp_path, {"p.csv": 0})
    out = tmp_path / "out"
    res = run(["batch", *trials, "--out", out, "--actuators", "theta1,nope,theta3"], capsys)
    assert res.code == 2 and "unknown coordinate 'nope'" in res.err and not out.exists()
    res = run(["batch", *trials, "--out", out, "--jobs", "2", "--scheduler", "tcp://127.0.0.1:1"], capsys)
    assert res.code == 2 and "exclude each other" in res.err and not out.exists()
    res = run(["batch", *trials, "--out", out, "--jobs", "0"], capsys)
    assert res.code == 2 and "--jobs" in res.err and not out.exists()


def test_a_trial_whose_folder_cannot_be_written_fails_with_3_and_the_others_run(tmp_path: Path, capsys) -> None:
    a, b = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300})
    out = tmp_path / "out"
    out.mkdir()
    (out / "a").write_text("a regular file where the folder should go\n", encoding="utf-8")
    res = run(["batch", a, b, "--out", out, "--quiet", "--jobs", "1"], capsys)
    assert res.code == 3, res.err
    summary = read_summary(out)
    assert [(r["status"], r["exit_code"]) for r in summary] == [("failed", "3"), ("ok", "0")]
    assert "not a directory" in summary[0]["message"] and (out / "b" / "run.json").is_file()
    assert (out / "a").read_text(encoding="utf-8").startswith("a regular file")


# --------------------------------------------------------------------------- resume and existing results


def test_resume_skips_up_to_date_trials_and_reruns_changed_ones(tmp_path: Path, capsys) -> None:
    a, b = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300})
    out = tmp_path / "out"
    assert run(["batch", a, b, "--out", out, "--quiet"], capsys).code == 0
    first = {f: snapshot(out / f) for f in ("a", "b")}
    res = run(["batch", a, b, "--out", out, "--quiet", "--resume"], capsys)
    assert res.code == 0, res.err
    assert {f: snapshot(out / f) for f in ("a", "b")} == first  # not rewritten: same bytes, inodes, mtimes
    summary = read_summary(out)
    assert [r["status"] for r in summary] == ["skipped", "skipped"]
    assert summary[0]["displacement_ok"] == str(N) and summary[0]["frames"] == str(N)

    write_trial(b, rows(N, start=301))  # new bytes for b
    summary_bytes = (out / "summary.csv").read_bytes()
    res = run(["batch", a, b, "--out", out, "--quiet", "--resume"], capsys)
    assert res.code == 2  # refused whole: nothing written, the summary as it was, the reason printed
    assert f"'{out / 'b'}' already holds results that are not up to date: they were made from other trial" in res.err
    assert "--overwrite" in res.err and "'a'" not in res.err
    assert (out / "summary.csv").read_bytes() == summary_bytes and snapshot(out / "b") == first["b"]
    res = run(["batch", a, b, "--out", out, "--quiet", "--resume", "--overwrite"], capsys)
    assert res.code == 0 and [r["status"] for r in read_summary(out)] == ["skipped", "ok"]
    assert snapshot(out / "a") == first["a"] and csvs(out / "b") == single_run(b, tmp_path / "single_b", capsys)

    res = run(["batch", a, b, "--out", out, "--quiet", "--resume", "--overwrite", "--s1", "0.02"], capsys)
    assert res.code == 0 and [r["status"] for r in read_summary(out)] == ["ok", "ok"]  # options changed: both rerun
    assert json.loads((out / "a" / "run.json").read_text(encoding="utf-8"))["options"]["s1"] == 0.02


def test_resume_reruns_a_folder_with_a_missing_file(tmp_path: Path, capsys) -> None:
    (a,) = make_trials(tmp_path, {"a.csv": 0})
    out = tmp_path / "out"
    assert run(["batch", a, "--out", out, "--quiet"], capsys).code == 0
    (out / "a" / "forces_multi_actuator.csv").unlink()
    assert run(["batch", a, "--out", out, "--quiet", "--resume", "--overwrite"], capsys).code == 0
    assert read_summary(out)[0]["status"] == "ok" and (out / "a" / "forces_multi_actuator.csv").is_file()


def test_existing_results_need_overwrite(tmp_path: Path, capsys) -> None:
    a, b = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300})
    out = tmp_path / "out"
    assert run(["batch", a, b, "--out", out, "--quiet"], capsys).code == 0
    before = {f: snapshot(out / f) for f in ("a", "b")}
    summary_before = snapshot(out)["summary.csv"]
    res = run(["batch", a, b, "--out", out, "--quiet"], capsys)
    assert res.code == 2  # issue 15 §4: refused, and summary.csv keeps the previous run's rows
    assert "2 of 2 trial folders already hold results, so nothing was written and summary.csv is unchanged" in res.err
    assert f"'{out / 'a'}' already holds results" in res.err and "Pass --overwrite" in res.err
    assert snapshot(out)["summary.csv"] == summary_before
    assert [r["status"] for r in read_summary(out)] == ["ok", "ok"]
    assert {f: snapshot(out / f) for f in ("a", "b")} == before and hidden_leftovers(out) == []


# ----------------------------------------------------------------------------------------- interrupts


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_sigint_after_the_first_trial_exits_130_and_leaves_no_half_file(
    jobs: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    trials = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300, "c.csv": 600})
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.csv").write_text("old summary\n", encoding="utf-8")
    write = runner_module._TrialWriter.write

    def write_then_sigint(self, planned, outcome):
        row = write(self, planned, outcome)
        os.kill(os.getpid(), signal.SIGINT)  # the guard turns it into Interrupted at the next check
        return row

    monkeypatch.setattr(runner_module._TrialWriter, "write", write_then_sigint)
    res = run(["batch", *trials, "--out", out, "--quiet", "--jobs", jobs], capsys)
    assert res.code == 130 and "interrupted by SIGINT" in res.err
    assert (out / "summary.csv").read_text(encoding="utf-8") == "old summary\n"
    written = [p.name for p in out.iterdir() if p.is_dir()]
    assert len(written) == 1  # exactly the first finished trial, complete
    assert f"1 trial folders written before it stay (complete): {written[0]}" in res.err
    assert "previous results untouched" not in res.err
    record = json.loads((out / written[0] / "run.json").read_text(encoding="utf-8"))
    assert sorted(p.name for p in (out / written[0]).iterdir()) == record["files"]
    assert hidden_leftovers(out) == []


# ----------------------------------------------------------------------------------- worker processes


def test_pool_worker_killed_once_is_retried(tmp_path: Path, capsys, monkeypatch) -> None:
    trials = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300, "c.csv": 600})
    marker = tmp_path / "b-killed-once"
    monkeypatch.setenv(TEST_EXIT_HOOK, f"b:{marker}")
    res = run(["batch", *trials, "--out", tmp_path / "out", "--quiet", "--jobs", "2"], capsys)
    assert res.code == 0, res.err
    assert marker.exists()  # the first attempt did die
    assert [r["status"] for r in read_summary(tmp_path / "out")] == ["ok", "ok", "ok"]
    monkeypatch.delenv(TEST_EXIT_HOOK)
    assert csvs(tmp_path / "out" / "b") == single_run(trials[1], tmp_path / "single", capsys)


def test_pool_trial_that_always_kills_its_worker_fails_alone(tmp_path: Path, capsys, monkeypatch) -> None:
    trials = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300, "c.csv": 600})
    monkeypatch.setenv(TEST_EXIT_HOOK, "b")
    res = run(["batch", *trials, "--out", tmp_path / "out", "--quiet", "--jobs", "2"], capsys)
    assert res.code == 4, res.err
    summary = read_summary(tmp_path / "out")
    assert [r["status"] for r in summary] == ["ok", "failed", "ok"]
    assert "worker process died" in summary[1]["message"] and summary[1]["exit_code"] == "4"
    assert not (tmp_path / "out" / "b").exists() and (tmp_path / "out" / "c" / "run.json").is_file()


# ------------------------------------------------------------------------------------------- progress


class _Terminal:
    def __init__(self, tty: bool):
        self.text, self.tty = "", tty

    def isatty(self) -> bool:
        return self.tty

    def write(self, s: str) -> None:
        self.text += s

    def flush(self) -> None:
        pass


def test_progress_bar_only_on_a_terminal_and_not_when_quiet() -> None:
    for tty, quiet, drawn in ((True, False, True), (False, False, False), (True, True, False)):
        stream = _Terminal(tty)
        bar = TrialProgress(3, stream=stream, quiet=quiet)
        for name in "abc":
            bar.advance(name)
        assert ("3/3 trials" in stream.text) == drawn and (stream.text == "") == (not drawn)
        if drawn:
            assert "1/3 trials" in stream.text and stream.text.endswith("\n")


def test_no_progress_bar_in_a_log(tmp_path: Path, capsys) -> None:
    trials = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300})
    res = run(["batch", *trials, "--out", tmp_path / "out", "--jobs", "1"], capsys)
    assert res.code == 0 and "trials [" not in res.err and "[#" not in res.err and "2 ok" in res.err


# ------------------------------------------------------------------------------------------------ Dask


def test_dask_missing_exits_2_with_the_install_hint(tmp_path: Path, capsys, monkeypatch) -> None:
    trials = make_trials(tmp_path, {"a.csv": 0})
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    res = run(["batch", *trials, "--out", tmp_path / "out", "--scheduler", "tcp://127.0.0.1:1"], capsys)
    assert res.code == 2 and 'pip install "limbmodel[dask]"' in res.err and "Traceback" not in res.err


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """A LocalCluster of 2 worker processes; trial 'killed_once' kills its worker on the first attempt
    and 'always_killed' on every attempt, once the file ``markers/always_killed_after`` exists (the test
    hook); a dead worker's trial is retried once."""
    distributed = pytest.importorskip("distributed", reason="dask.distributed is the optional [dask] extra")
    import dask

    marker = tmp_path_factory.mktemp("markers") / "killed_once"
    old = os.environ.get(TEST_EXIT_HOOK)
    after = marker.parent / "always_killed_after"
    os.environ[TEST_EXIT_HOOK] = f"killed_once:{marker},always_killed@{after}"  # inherited by the worker processes
    try:
        with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
            cluster = distributed.LocalCluster(
                n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
            )
        with cluster:
            yield cluster.scheduler_address, marker
    finally:
        if old is None:
            os.environ.pop(TEST_EXIT_HOOK, None)
        else:
            os.environ[TEST_EXIT_HOOK] = old


def test_dask_cluster_writes_the_same_files_as_the_local_pool(dask_cluster, tmp_path: Path, capsys) -> None:
    address, _ = dask_cluster
    trials = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300, "sub/a.csv": 600})
    res = run(["batch", *trials, "--out", tmp_path / "dask", "--quiet", "--scheduler", address], capsys)
    assert res.code == 0, res.err
    assert run(["batch", *trials, "--out", tmp_path / "pool", "--quiet", "--jobs", "2"], capsys).code == 0
    for folder in ("a", "b", "a-2"):
        assert csvs(tmp_path / "dask" / folder) == csvs(tmp_path / "pool" / folder) != {}
        record = json.loads((tmp_path / "dask" / folder / "run.json").read_text(encoding="utf-8"))
        assert record["options"]["scheduler"] == address and record["versions"]["pinocchio"]


def test_dask_retries_a_killed_worker_and_reports_a_trial_that_fails_twice(
    dask_cluster, tmp_path: Path, capsys
) -> None:
    """Two batches of two trials: a trial killed once is retried and succeeds; one killed twice is reported, the other
    still runs. Dask counts a worker's death against every trial the worker holds, so the killer waits (test hook)
    until the innocent trial's files are written: a worker that dies before it has sent the innocent trial's result
    would count that death against it too, and two such deaths would fail it."""
    address, marker = dask_cluster
    trials = make_trials(tmp_path, {"a.csv": 0, "killed_once.csv": 300, "b.csv": 500, "always_killed.csv": 600})
    report = run_batch(trials[:2], tmp_path / "once", scheduler=address, analysis={"load_scales": (1.0,)})
    assert marker.exists()  # killed_once's first attempt did kill its worker
    assert [t.status for t in report.trials] == ["ok", "ok"] and report.exit_code == 0
    assert csvs(tmp_path / "once" / "killed_once") == single_run(trials[1], tmp_path / "single", capsys)
    out = tmp_path / "always"
    (marker.parent / "always_killed_after").symlink_to(out / "b" / "run.json")  # exists once b is written
    report = run_batch(trials[2:], out, scheduler=address, analysis={"load_scales": (1.0,)})
    messages = [t.message for t in report.trials]
    assert [t.status for t in report.trials] == ["ok", "failed"] and report.exit_code == 4, messages
    assert "KilledWorker" in report.trials[1].message
    assert [r["status"] for r in read_summary(out)] == ["ok", "failed"]
    assert not (out / "always_killed").exists() and (out / "b" / "run.json").is_file()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_dask_scheduler_and_worker_started_from_the_command_line(tmp_path: Path, capsys) -> None:
    distributed = pytest.importorskip("distributed", reason="dask.distributed is the optional [dask] extra")
    dask_cli = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")
    if dask_cli is None:
        pytest.skip("the dask command is not installed")
    address = f"tcp://127.0.0.1:{_free_port()}"
    env = {k: v for k, v in os.environ.items() if k != TEST_EXIT_HOOK}
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
    scheduler = subprocess.Popen(
        [dask_cli, "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1], "--no-dashboard"], **quiet
    )
    worker = subprocess.Popen(
        [dask_cli, "worker", address, "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1", "--no-dashboard"],
        **quiet,
    )
    try:
        deadline = time.monotonic() + 90
        ready = False
        while not ready and time.monotonic() < deadline:  # poll the scheduler until the worker has joined
            assert scheduler.poll() is None and worker.poll() is None, "dask scheduler or worker exited"
            with contextlib.suppress(OSError, TimeoutError), distributed.Client(address, timeout="2s") as client:
                ready = len(client.scheduler_info()["workers"]) >= 1
        assert ready, "the dask worker did not join the scheduler within 90 s"
        trials = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300})
        res = run(["batch", *trials, "--out", tmp_path / "dask", "--quiet", "--scheduler", address], capsys)
        assert res.code == 0, res.err
    finally:
        for p in (worker, scheduler):
            p.terminate()
        for p in (worker, scheduler):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    assert run(["batch", *trials, "--out", tmp_path / "pool", "--quiet", "--jobs", "2"], capsys).code == 0
    for t in trials:
        assert csvs(tmp_path / "dask" / t.stem) == csvs(tmp_path / "pool" / t.stem) != {}
