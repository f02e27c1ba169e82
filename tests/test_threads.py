"""Threads: one LimbModel shared by several threads gives results bit-identical to a single-threaded run,
and the kernel's frame loops release the GIL (docs/threads.md)."""

from __future__ import annotations

import dataclasses
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from limbmodel.io.demo import demo_trial_path
from limbmodel.io.trial import read_trial
from limbmodel.model.limb import load
from limbmodel.physics.kinematics import DisplacementSolver, solve_displacement
from limbmodel.pipeline import analyze


def _arrays(obj, prefix: str = "") -> dict[str, np.ndarray]:
    """Every numeric array reachable from a result (dataclass fields and dicts of them), by dotted name."""
    out: dict[str, np.ndarray] = {}
    if isinstance(obj, np.ndarray) and obj.dtype.kind in "biuf":
        out[prefix] = obj
    elif isinstance(obj, dict):
        for key, value in obj.items():
            out.update(_arrays(value, f"{prefix}[{key}]"))
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            if f.name != "trial":
                out.update(_arrays(getattr(obj, f.name), f"{prefix}.{f.name}"))
    return out


def _assert_identical(a, b) -> None:
    arrays_a, arrays_b = _arrays(a), _arrays(b)
    assert arrays_a.keys() == arrays_b.keys() and len(arrays_a) >= 5
    for name, x in arrays_a.items():
        assert np.array_equal(x, arrays_b[name], equal_nan=True), name


@pytest.fixture(scope="module")
def trials():
    """The demo trial, and the demo played backwards (another trial of the same length)."""
    demo = read_trial(demo_trial_path())
    backwards = dataclasses.replace(
        demo,
        path=None,
        r1_m=demo.r1_m[::-1].copy(),
        theta11_rad=demo.theta11_rad[::-1].copy(),
        Fd_N=demo.Fd_N[::-1].copy(),
        Td7_Nm=demo.Td7_Nm[::-1].copy(),
    )
    return [demo, backwards]


def test_two_threads_analysing_two_trials_with_one_model_match_one_thread(trials):
    limb = load()
    alone = [analyze(t, limb=limb, dynamics=True, compare_static=True) for t in trials]
    with ThreadPoolExecutor(max_workers=2) as pool:
        threaded = list(pool.map(lambda t: analyze(t, limb=limb, dynamics=True, compare_static=True), trials * 2))
    for k, result in enumerate(threaded):
        _assert_identical(result, alone[k % 2])


def test_solve_displacement_in_threads_on_one_model_matches_one_thread(trials):
    limb = load()
    inputs = [t.inputs for t in trials]
    alone = [solve_displacement(limb, x) for x in inputs]
    with ThreadPoolExecutor(max_workers=4) as pool:
        threaded = list(pool.map(lambda x: solve_displacement(limb, x), inputs * 4))
    for k, motion in enumerate(threaded):
        _assert_identical(motion, alone[k % 2])


def test_one_solver_used_by_two_threads_serializes_its_calls(trials):
    """A DisplacementSolver holds continuation state: calls from two threads wait their turn, never interleave."""
    limb = load()
    solver = DisplacementSolver(limb)
    x = trials[0].inputs
    q0 = limb.natural_posture(*x[0])
    expected = [solver.solve(q0, v).q for v in x[:50]]
    with ThreadPoolExecutor(max_workers=2) as pool:
        got = list(pool.map(lambda v: solver.solve(q0, v).q, list(x[:50])))
    for a, b in zip(expected, got, strict=True):
        assert np.array_equal(a, b, equal_nan=True)


def test_the_frame_loop_releases_the_gil(trials):
    """While a thread solves a long trial in the kernel, this thread runs Python.

    With a switch interval of 100 s, a thread holding the GIL keeps it until it blocks or releases it: this
    thread, waiting for the worker to start, runs again only when the worker's kernel call releases the GIL
    (it then finds the call unfinished) or, were the GIL held through the loop, when the worker has finished.
    """
    limb = load()
    x = np.ascontiguousarray(np.concatenate([trials[0].inputs, trials[0].inputs[::-1]] * 10))  # ~18 000 frames
    solver = DisplacementSolver(limb)
    finished = threading.Event()

    def work() -> None:
        solver.core.run(x, None)
        finished.set()

    interval = sys.getswitchinterval()
    sys.setswitchinterval(100.0)
    try:
        worker = threading.Thread(target=work)
        worker.start()  # returns once this thread has the GIL back
        ran_during_the_loop = not finished.is_set()
        worker.join()
    finally:
        sys.setswitchinterval(interval)
    assert ran_during_the_loop and finished.is_set()
