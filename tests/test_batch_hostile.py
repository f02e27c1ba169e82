"""limbmodel batch under hostile use (issue 15 §4, issue 20 #13, #14 and its batch and --resume messages).

Signals and kills are ordered by hooks, never by timing: the CLI runs in a subprocess whose pool
(limbmodel/batch/local.py) is patched to send the process a signal at a named point, and to record
the pid of each worker it starts in a folder. Waiting for a process to die is a poll with a deadline.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_batch import N, hidden_leftovers, make_trials, read_summary
from test_cli import COL, assert_no_traceback, rows, run, snapshot, write_trial

from limbmodel.batch import run_batch
from limbmodel.batch.dask_backend import ClusterError, check_address
from limbmodel.batch.worker import TEST_EXIT_HOOK
from limbmodel.errors import InvalidParameterError

POSIX = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals and /proc")

# The CLI in a subprocess: the parent writes DIR/<pid> for each worker it starts, and sends itself SIG, COUNT
# times, at the N-th job it gives a worker ("send:N") or when a result is first ready to be read ("ready:1").
HOOKED_BATCH = """
import os, signal, sys
import limbmodel.batch.local as local
sig, where, count, pids = getattr(signal, sys.argv[1]), sys.argv[2], int(sys.argv[3]), sys.argv[4]
real_init = local._Worker.__init__
def init(self, context):
    real_init(self, context)
    open(os.path.join(pids, str(self.process.pid)), "w").close()
local._Worker.__init__ = init
kind, _, at = where.partition(":")
seen = [0]
def fire():
    seen[0] += 1
    if seen[0] == int(at):
        for _ in range(count):
            os.kill(os.getpid(), sig)
if kind == "send":
    real_send = local._Worker.send
    def send(self, job):
        real_send(self, job)
        fire()
    local._Worker.send = send
elif kind == "ready":
    real_wait = local.wait
    def wait(objects, timeout=None):
        ready = real_wait(objects, timeout)
        if any(not isinstance(r, int) for r in ready):
            fire()
        return ready
    local.wait = wait
from limbmodel.cli import main
sys.exit(main(sys.argv[5:]))
"""


def hooked_batch(sig: str, where: str, count: int, pids: Path, argv: list, **kwargs) -> subprocess.Popen:
    pids.mkdir(exist_ok=True)
    cmd = [sys.executable, "-c", HOOKED_BATCH, sig, where, str(count), str(pids), *map(str, argv)]
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            **kwargs)  # fmt: skip


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (an orphaned zombie may wait for a reaper)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def wait_until(condition, timeout_s: float, what: str) -> None:
    """Poll ``condition`` until it holds; fail after ``timeout_s`` seconds."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"not within {timeout_s} s: {what}"
        time.sleep(0.02)


def worker_pids(pids: Path) -> list[int]:
    return [int(p.name) for p in pids.iterdir()]


# ----------------------------------------------------------------------------- issue 20 #13: interrupts


@POSIX
@pytest.mark.parametrize(
    ("sig", "where", "count"),
    [("SIGINT", "send:1", 1), ("SIGTERM", "send:2", 1), ("SIGINT", "ready:1", 1), ("SIGINT", "send:2", 2),
     ("SIGTERM", "ready:1", 2)],
)  # fmt: skip
def test_interrupted_pool_batch_exits_promptly_and_leaves_no_worker(
    sig: str, where: str, count: int, tmp_path: Path
) -> None:
    """SIGINT or SIGTERM (once, or twice) while jobs are handed out or a result waits in its pipe: the batch exits
    128 + signal within the timeout, summary.csv as it was, every committed folder complete, no worker left."""
    trials = make_trials(tmp_path, {f"t{i}.csv": 100 * i for i in range(4)})
    for t in trials:  # 300 rows: a result bigger than a pipe's buffer
        write_trial(t, rows(300, start=int(t.stem[1:]) * 100))
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.csv").write_text("old summary\n", encoding="utf-8")
    pids = tmp_path / "pids"
    p = hooked_batch(sig, where, count, pids, ["batch", *trials, "--out", out, "--quiet", "--jobs", "2"])
    try:
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 128 + getattr(signal, sig), err
    assert f"interrupted by {sig}" in err
    assert_no_traceback(err)
    assert (out / "summary.csv").read_text(encoding="utf-8") == "old summary\n"
    for folder in (q for q in out.iterdir() if q.is_dir()):
        record = json.loads((folder / "run.json").read_text(encoding="utf-8"))
        assert sorted(q.name for q in folder.iterdir()) == record["files"]
    assert hidden_leftovers(out) == []
    assert worker_pids(pids), "the hook saw no worker start"
    wait_until(lambda: not any(alive(pid) for pid in worker_pids(pids)), 10, "the workers are gone")


# ----------------------------------------------------------------------------- issue 20 #14: orphans


@POSIX
def test_sigkill_of_the_parent_takes_its_workers_with_it(tmp_path: Path) -> None:
    """Trial a holds its worker (the test hook waits for a file that never comes); b is written, so its worker is
    idle waiting for a job. SIGKILL of the parent then ends both workers, busy and idle."""
    a, b = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300})
    out, pids = tmp_path / "out", tmp_path / "pids"
    env = {**os.environ, TEST_EXIT_HOOK: f"a@{tmp_path / 'never'}"}
    p = hooked_batch("SIGINT", "send:0", 0, pids, ["batch", a, b, "--out", out, "--quiet", "--jobs", "2"], env=env)
    try:
        wait_until(lambda: len(worker_pids(pids)) == 2 and (out / "b" / "run.json").is_file() or p.poll() is not None,
                   120, "two workers started and trial b written")  # fmt: skip
        assert p.poll() is None, p.communicate()[1]
        workers = worker_pids(pids)
        assert all(alive(pid) for pid in workers)
        p.kill()
        p.wait(timeout=30)
        wait_until(lambda: not any(alive(pid) for pid in workers), 30, "the orphaned workers are gone")
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        p.stdout.close()
        p.stderr.close()


# ---------------------------------------------------------------------- issue 15 §4: refused and resumed runs


def test_a_refused_rerun_writes_nothing_and_says_why(tmp_path: Path, capsys) -> None:
    a, b, c = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300, "c.csv": 600})
    out = tmp_path / "out"
    assert run(["batch", a, b, "--out", out, "--quiet"], capsys).code == 0
    before = {name: snapshot(out / name) for name in ("a", "b")}
    summary = (out / "summary.csv").read_bytes()
    res = run(["batch", a, b, c, "--out", out, "--quiet"], capsys)  # c is new; a and b exist
    assert res.code == 2 and res.err.count("\n") == 1, res.err
    assert "2 of 3 trial folders already hold results" in res.err and "--overwrite" in res.err
    assert (out / "summary.csv").read_bytes() == summary and not (out / "c").exists()
    assert {name: snapshot(out / name) for name in ("a", "b")} == before and hidden_leftovers(out) == []


def _flagged_trial(path: Path) -> Path:
    data = rows(N, start=100)
    for r in data[5:8]:
        r[COL["r1x_mm"]] = "900"  # unreachable: 3 flagged frames
    return write_trial(path, data)


def test_a_resumed_trial_keeps_its_outcome_and_the_columns_their_order(tmp_path: Path, capsys) -> None:
    (good,) = make_trials(tmp_path, {"good.csv": 0})
    far = _flagged_trial(tmp_path / "far.csv")
    out = tmp_path / "out"
    argv = ["batch", good, far, "--out", out, "--quiet", "--load-scale", "2,1", "--jobs", "1"]
    assert run(argv, capsys).code == 1
    with (out / "summary.csv").open(encoding="utf-8", newline="") as f:
        columns = next(csv.reader(f))
    first = read_summary(out)
    res = run([*argv, "--resume"], capsys)
    assert res.code == 1, res.err  # the skipped flagged trial counts
    with (out / "summary.csv").open(encoding="utf-8", newline="") as f:
        assert next(csv.reader(f)) == columns
    assert columns[5:-2] == [
        f"{stem}_{what}" for stem in ("displacement", "forces_three_actuator", "forces_three_actuator_k2",
                                      "forces_multi_actuator", "forces_multi_actuator_k2") for what in ("ok", "flagged")
    ]  # fmt: skip
    resumed = read_summary(out)
    assert [(r["status"], r["exit_code"]) for r in resumed] == [("skipped", "0"), ("skipped", "1")]
    for before, after in zip(first, resumed, strict=True):
        assert {k: v for k, v in after.items() if k.endswith(("_ok", "_flagged"))} == {
            k: v for k, v in before.items() if k.endswith(("_ok", "_flagged"))
        }
    assert resumed[1]["displacement_flagged"] == "3" and "recorded outcome: flagged" in resumed[1]["message"]
    assert "displacement 3" in resumed[1]["message"] and "recorded outcome: ok" in resumed[0]["message"]


@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        ("delete", "result file 'forces_multi_actuator.csv' listed in its run.json is missing"),
        ("empty", "result file 'displacement.csv' has 0 bytes where its run.json records"),
        ("truncate", "result file 'displacement.csv' has"),
        ("same_size", "result file 'displacement.csv' differs from its run.json record (SHA-256)"),
    ],
)
def test_resume_names_a_damaged_result_file(damage: str, reason: str, tmp_path: Path, capsys) -> None:
    (a,) = make_trials(tmp_path, {"a.csv": 0})
    out = tmp_path / "out"
    assert run(["batch", a, "--out", out, "--quiet"], capsys).code == 0
    displacement = out / "a" / "displacement.csv"
    data = displacement.read_bytes()
    if damage == "delete":
        (out / "a" / "forces_multi_actuator.csv").unlink()
    elif damage == "empty":
        displacement.write_bytes(b"")
    elif damage == "truncate":
        displacement.write_bytes(data[: len(data) // 2])
    else:
        displacement.write_bytes(data[:-2] + (b"9\n" if data[-2:] != b"9\n" else b"8\n"))
    summary = (out / "summary.csv").read_bytes()
    res = run(["batch", a, "--out", out, "--quiet", "--resume"], capsys)
    assert res.code == 2 and reason in res.err and "other trial bytes" not in res.err, res.err
    assert (out / "summary.csv").read_bytes() == summary
    res = run(["batch", a, "--out", out, "--quiet", "--resume", "--overwrite"], capsys)
    assert res.code == 0 and read_summary(out)[0]["status"] == "ok"
    assert displacement.read_bytes() == data
    assert run(["batch", a, "--out", out, "--quiet", "--resume"], capsys).code == 0
    assert read_summary(out)[0]["status"] == "skipped"


def test_resume_does_not_trust_a_run_json_without_file_sizes(tmp_path: Path, capsys) -> None:
    (a,) = make_trials(tmp_path, {"a.csv": 0})
    out = tmp_path / "out"
    assert run(["batch", a, "--out", out, "--quiet"], capsys).code == 0
    record = json.loads((out / "a" / "run.json").read_text(encoding="utf-8"))
    assert record["file_digests"]["displacement.csv"]["bytes"] == (out / "a" / "displacement.csv").stat().st_size
    del record["file_digests"]
    (out / "a" / "run.json").write_text(json.dumps(record), encoding="utf-8")
    res = run(["batch", a, "--out", out, "--quiet", "--resume"], capsys)
    assert res.code == 2 and "records no file sizes" in res.err


# -------------------------------------------------------------------------------- whole-batch refusals


def test_a_kernel_mismatch_refuses_the_whole_batch(tmp_path: Path, capsys, monkeypatch) -> None:
    import pinocchio

    import limbmodel.model.kernel as kernel

    trials = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300})
    monkeypatch.setattr(kernel, "_module", None)
    monkeypatch.setattr(pinocchio, "__version__", "0.0.1")
    out = tmp_path / "out"
    res = run(["batch", *trials, "--out", out, "--jobs", "2"], capsys)
    assert res.code == 2 and res.err.count("\n") == 1 and "Pinocchio 0.0.1 is installed" in res.err, res.err
    assert not out.exists() and "bad_input" not in res.err


def test_a_worker_with_a_mismatched_kernel_fails_its_trial_not_as_bad_input(tmp_path: Path, monkeypatch) -> None:
    """A Dask worker's install can differ from the client's: its trials are 'failed' with the message, exit 2."""
    import limbmodel.batch.local as local
    from limbmodel.errors import KernelMismatchError

    def mismatched(job, progress=None):
        raise KernelMismatchError("limbmodel's kernel was built against Pinocchio 9.9.9")

    monkeypatch.setattr(local, "run_job", mismatched)
    trials = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300})
    report = run_batch(trials, tmp_path / "out", jobs=1)
    assert [(t.status, t.exit_code) for t in report.trials] == [("failed", 2), ("failed", 2)]
    assert all("KernelMismatchError: limbmodel's kernel was built against" in t.message for t in report.trials)


def test_a_pool_worker_reads_its_trial_and_refuses_bytes_changed_since_the_check(tmp_path: Path, monkeypatch) -> None:
    """Pool jobs carry the trial's path and SHA-256, not its arrays: a file rewritten after the batch checked it is
    bad input (the worker's TrialFormatError crosses the pipe as a LimbModelError with its message)."""
    import limbmodel.batch.runner as runner

    a, b = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300})
    real_plan = runner.plan_batch

    def plan_then_rewrite_b(*args, **kwargs):
        planned = real_plan(*args, **kwargs)
        write_trial(b, rows(N, start=301))
        return planned

    monkeypatch.setattr(runner, "plan_batch", plan_then_rewrite_b)
    report = run_batch([a, b], tmp_path / "out", jobs=2)
    assert [(t.status, t.exit_code) for t in report.trials] == [("ok", 0), ("bad_input", 2)]
    assert str(b) in report.trials[1].message and "changed after the batch checked it" in report.trials[1].message
    assert not (tmp_path / "out" / "b").exists()


def test_jobs_and_scheduler_are_refused_together_by_the_api(tmp_path: Path) -> None:
    (a,) = make_trials(tmp_path, {"a.csv": 0})
    with pytest.raises(InvalidParameterError, match="exclude each other"):
        run_batch([a], tmp_path / "out", jobs=2, scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(InvalidParameterError, match="whole number >= 1"):
        run_batch([a], tmp_path / "out", jobs=0)
    assert not (tmp_path / "out").exists()


def test_an_unwritable_summary_is_reported_after_the_trials_are_written(tmp_path: Path, capsys) -> None:
    trials = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300})
    out = tmp_path / "out"
    (out / "summary.csv").mkdir(parents=True)  # not writable as a file, even for root
    res = run(["batch", *trials, "--out", out, "--quiet", "--jobs", "1"], capsys)
    assert res.code == 3, res.err
    assert "2 trial folders written" in res.err and "summary.csv could not be written" in res.err
    assert "previous results untouched" not in res.err and "nothing" not in res.err
    assert (out / "a" / "run.json").is_file() and (out / "b" / "run.json").is_file()


# ------------------------------------------------------------------------------------------------ Dask


def test_scheduler_addresses_are_checked_for_their_form() -> None:
    assert check_address("tcp://127.0.0.1:8786") == ("tcp", "127.0.0.1", 8786)
    assert check_address("node7:8786") == ("tcp", "node7", 8786)
    assert check_address("tls://[::1]:8786") == ("tls", "::1", 8786)
    assert check_address("inproc://10.0.0.1/123/1")[0] == "inproc"
    for bad in ("foo", "tcp://foo", "tcp://:8786", "tcp://h:0", "tcp://h:99999", "tcp://h:80/x", "http://h:80", ""):
        with pytest.raises(ClusterError, match="not a Dask scheduler address"):
            check_address(bad)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    ("address", "needle"),
    [("foo", "'foo' is not a Dask scheduler address"), (f"tcp://127.0.0.1:{_free_port()}", "cannot reach")],
)
def test_a_bad_scheduler_fails_in_one_line_fast(address: str, needle: str, tmp_path: Path) -> None:
    """In a subprocess, so that a traceback printed at interpreter exit ("Exception ignored") is seen too."""
    pytest.importorskip("distributed", reason="dask.distributed is the optional [dask] extra")
    (a,) = make_trials(tmp_path, {"a.csv": 0})
    t0 = time.monotonic()
    cmd = [sys.executable, "-m", "limbmodel", "batch", str(a), "--out", str(tmp_path / "out"), "--scheduler", address]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    elapsed = time.monotonic() - t0
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and needle in p.stderr and "Exception ignored" not in p.stderr, p.stderr
    assert elapsed < 15, f"took {elapsed:.1f} s"  # was 21 s; a refused connection needs no timeout at all
    assert not (tmp_path / "out").exists()


def test_a_peer_that_never_answers_is_not_waited_for(tmp_path: Path) -> None:
    """A listening socket that never answers (the kernel accepts the connection): a distributed.Client would wait
    for ever; the batch gives up after CONNECT_TIMEOUT_S, in one line."""
    pytest.importorskip("distributed", reason="dask.distributed is the optional [dask] extra")
    from limbmodel.batch.dask_backend import CONNECT_TIMEOUT_S

    (a,) = make_trials(tmp_path, {"a.csv": 0})
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        address = f"tcp://127.0.0.1:{silent.getsockname()[1]}"
        t0 = time.monotonic()
        cmd = [sys.executable, "-m", "limbmodel", "batch", str(a), "--out", str(tmp_path / "out"), "--scheduler",
               address]  # fmt: skip
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
        elapsed = time.monotonic() - t0
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and f"no Dask scheduler answers at '{address}'" in p.stderr, p.stderr
    assert elapsed < CONNECT_TIMEOUT_S + 20, f"took {elapsed:.1f} s"
    assert not (tmp_path / "out").exists()


def test_dask_with_no_worker_fails_the_trials_after_the_grace_period(tmp_path: Path, monkeypatch) -> None:
    distributed = pytest.importorskip("distributed", reason="dask.distributed is the optional [dask] extra")
    import limbmodel.batch.dask_backend as dask_backend

    monkeypatch.setattr(dask_backend, "NO_WORKERS_GRACE_S", 0.5)
    monkeypatch.setattr(dask_backend, "_WORKER_CHECK_S", 0.1)
    trials = make_trials(tmp_path, {"a.csv": 0, "b.csv": 300})
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=":0") as cluster:
        report = run_batch(trials, tmp_path / "out", scheduler=cluster.scheduler_address)
    assert [t.status for t in report.trials] == ["failed", "failed"] and report.exit_code == 4
    assert all("had no worker for 0.5 s" in t.message for t in report.trials), report.trials
    assert [r["status"] for r in read_summary(tmp_path / "out")] == ["failed", "failed"]


@pytest.mark.slow
def test_dask_whose_only_worker_dies_mid_trial_fails_it_instead_of_waiting(tmp_path: Path, monkeypatch) -> None:
    """A scheduler and one worker without a nanny (nothing restarts it), from the dask command; the worker dies
    (test hook) on trial a: the batch reports a failed after the grace period, where it used to wait for ever."""
    import shutil

    distributed = pytest.importorskip("distributed", reason="dask.distributed is the optional [dask] extra")
    import limbmodel.batch.dask_backend as dask_backend

    dask_cli = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")
    if dask_cli is None:
        pytest.skip("the dask command is not installed")
    monkeypatch.setattr(dask_backend, "NO_WORKERS_GRACE_S", 1.0)
    monkeypatch.setattr(dask_backend, "_WORKER_CHECK_S", 0.1)
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {k: v for k, v in os.environ.items() if k != TEST_EXIT_HOOK}
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    scheduler = subprocess.Popen([dask_cli, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                                 env=env, **quiet)  # fmt: skip
    worker = subprocess.Popen(
        [dask_cli, "worker", address, "--host", "127.0.0.1", "--no-nanny", "--nthreads", "1", "--no-dashboard"],
        env={**env, TEST_EXIT_HOOK: "a"}, **quiet,
    )  # fmt: skip
    try:

        def joined() -> bool:
            assert scheduler.poll() is None and worker.poll() is None, "dask scheduler or worker exited"
            try:
                with distributed.Client(address, timeout="2s") as client:
                    return len(client.scheduler_info()["workers"]) >= 1
            except (OSError, TimeoutError):
                return False

        wait_until(joined, 90, "the dask worker joined the scheduler")
        (a,) = make_trials(tmp_path, {"a.csv": 0})
        report = run_batch([a], tmp_path / "out", scheduler=address)
        assert worker.wait(timeout=30) == 70  # the hook killed it
        assert [(t.status, t.exit_code) for t in report.trials] == [("failed", 4)]
        assert "had no worker for 1 s" in report.trials[0].message
    finally:
        for proc in (worker, scheduler):
            if proc.poll() is None:
                proc.terminate()
        for proc in (worker, scheduler):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
