"""Every public entry point and every kernel call refuses bad arrays with a LimbModelError: never a crash.

Each group of cases runs in a subprocess (this file run as a script), so that a crash of the interpreter
(abort 134, SIGFPE 136, SIGSEGV 139) fails the test instead of ending the test run. A case is either
``refused`` (it must raise a :class:`~limbmodel.errors.LimbModelError` whose message names the argument)
or ``accepted`` (another real dtype, a list or a non-contiguous array: converted, and the call succeeds).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REFUSED, ACCEPTED = "refused", "accepted"


def _cases(group: str):
    """(name, call, expected, word the message must contain) of one group, built in the subprocess."""
    import dataclasses

    import numpy as np

    from limbmodel.io.demo import demo_trial_path
    from limbmodel.io.trial import read_trial
    from limbmodel.model.kernel import kernel_module
    from limbmodel.model.limb import load
    from limbmodel.physics.closure import ClosureEvaluator, closure_jacobian, closure_residual
    from limbmodel.physics.kinematics import BranchTracker, DisplacementSolver, solve_displacement
    from limbmodel.physics.rates import RatesSolver, solve_rates
    from limbmodel.physics.sharing import multi_actuator
    from limbmodel.physics.statics import Statics, ThreeActuatorSolver, three_actuator
    from limbmodel.pipeline import analyze

    k = kernel_module()
    limb = load()
    full = read_trial(demo_trial_path())
    n = 12
    trial = dataclasses.replace(
        full, t_s=full.t_s[:n], r1_m=full.r1_m[:n], theta11_rad=full.theta11_rad[:n], Fd_N=full.Fd_N[:n],
        Td7_Nm=full.Td7_Nm[:n],
    )  # fmt: skip
    x, t = trial.inputs, trial.t_s
    nq = limb.nq
    q = limb.natural_posture(*x[0])
    strided = np.zeros((n, 6))[:, ::2] + x  # a non-contiguous view with the right values
    complex_x = x.astype(complex)
    strings = np.array([["a", "b", "c"]] * n, dtype=object)

    if group == "solve_displacement":
        yield "locked_values (N, 4)", lambda: solve_displacement(limb, np.zeros((n, 4))), REFUSED, "locked_values"
        yield "locked_values (3,)", lambda: solve_displacement(limb, x[0]), REFUSED, "locked_values"
        yield "locked_values (0, 3)", lambda: solve_displacement(limb, np.zeros((0, 3))), REFUSED, "locked_values"
        yield "locked_values complex", lambda: solve_displacement(limb, complex_x), REFUSED, "locked_values"
        yield "locked_values strings", lambda: solve_displacement(limb, strings), REFUSED, "locked_values"
        yield "locked_values int", lambda: solve_displacement(limb, np.zeros((n, 3), int)), ACCEPTED, ""
        yield "locked_values strided", lambda: solve_displacement(limb, strided), ACCEPTED, ""
        yield "locked_values list", lambda: solve_displacement(limb, x.tolist()), ACCEPTED, ""
        yield "t_s shorter", lambda: solve_displacement(limb, x, t[:-1]), REFUSED, "t_s"
        yield "t_s longer", lambda: solve_displacement(limb, x, np.arange(n + 1.0)), REFUSED, "t_s"
        yield "t_s 2-D", lambda: solve_displacement(limb, x, t[:, None]), REFUSED, "t_s"
        yield "q0 (1,)", lambda: solve_displacement(limb, x, q0=np.zeros(1)), REFUSED, "q0"
        yield "q0 (16,)", lambda: solve_displacement(limb, x, q0=np.zeros(nq + 1)), REFUSED, "q0"
        yield "q0 complex", lambda: solve_displacement(limb, x, q0=q.astype(complex)), REFUSED, "q0"
        yield (
            "other locked, q0 (1,)",
            lambda: solve_displacement(limb, np.zeros((n, 3)), locked=("theta1", "theta2", "theta3"), q0=np.zeros(1)),
            REFUSED,
            "q0",
        )
    elif group == "DisplacementSolver":
        s = DisplacementSolver(limb)

        def repeated():  # the heap corruption: a short q_guess, many times
            for _ in range(300):
                try:
                    s.solve(np.zeros(1), x[0])
                except Exception as exc:
                    last = exc
            raise last

        yield "solve q_guess (1,) x300", repeated, REFUSED, "q_guess"
        yield "solve values (4,)", lambda: s.solve(q, np.zeros(4)), REFUSED, "locked_values"
        yield "solve values complex", lambda: s.solve(q, x[0].astype(complex)), REFUSED, "locked_values"
        yield "solve q_guess strings", lambda: s.solve(np.array(["a"] * nq), x[0]), REFUSED, "q_guess"
        yield "solve int q_guess", lambda: s.solve(np.zeros(nq, int), x[0]), ACCEPTED, ""
        yield "reachable (2,)", lambda: s.reachable(np.zeros(2)), REFUSED, "locked_values"
        yield "closed_jacobian (1,)", lambda: s.closed_jacobian(np.zeros(1)), REFUSED, "q"
        yield "conditioning (11, 12)", lambda: s.conditioning(np.zeros((11, 12))), REFUSED, "jf"
        yield "conditioning strided", lambda: s.conditioning(np.eye(24)[::2, ::2]), ACCEPTED, ""
    elif group == "BranchTracker":
        s = DisplacementSolver(limb)
        yield "q0 (1,)", lambda: BranchTracker(s, np.zeros(1)), REFUSED, "q0"
        tracker = BranchTracker(s, q)
        yield "start_at q (2,)", lambda: tracker.start_at(np.zeros(2), x[0]), REFUSED, "q_guess"
        yield "start_at values (1,)", lambda: tracker.start_at(q, np.zeros(1)), REFUSED, "locked_values"
        yield "step (2,)", lambda: tracker.step(np.zeros(2)), REFUSED, "locked_values"
        yield "step (1, 3)", lambda: tracker.step(np.zeros((1, 3))), REFUSED, "locked_values"
        yield "run (N,)", lambda: tracker.run(np.zeros(n)), REFUSED, "locked_values"
        yield "run (N, 2)", lambda: tracker.run(np.zeros((n, 2))), REFUSED, "locked_values"
        yield "run strided", lambda: tracker.run(strided), ACCEPTED, ""
    elif group == "kernel.Displacement":
        core = DisplacementSolver(limb).core

        def call_back(done, total):
            pass

        def made(**change):
            s = DisplacementSolver(limb)
            args = dict(
                limb=limb.kernel, locked=tuple(s.locked_idx.tolist()), free=tuple(s.free_idx.tolist()),
                q_scale=s.q_scale, free_angles=s.free_angle_idx.tolist(), jacobian_scale=np.ones((12, 12)),
                wrist_xy=(0, 1), reach_m=0.5, r1z_m=0.0, tolerance=1e-10, max_iterations=30, max_backtracks=20,
                max_input_step=0.05, min_input_step=1e-5, max_input_path=6.0, max_deviation_ratio=1.0,
                deviation_floor=1e-6, max_substeps=500,
            )  # fmt: skip
            args.update(change)
            return k.Displacement(**args)

        yield "run progress_every 0", lambda: core.run(x, call_back, 0), REFUSED, "progress_every"
        yield "run progress_every -1", lambda: core.run(x, call_back, -1), REFUSED, "progress_every"
        yield "run (N, 4)", lambda: core.run(np.zeros((n, 4)), None), REFUSED, "values"
        yield "run (N,)", lambda: core.run(np.zeros(n), None), REFUSED, "values"
        yield "run int", lambda: core.run(np.zeros((n, 3), int), None), ACCEPTED, ""
        yield "solve q_guess (1,)", lambda: core.solve(np.zeros(1), x[0]), REFUSED, "q_guess"
        yield "solve values (2,)", lambda: core.solve(q, np.zeros(2)), REFUSED, "values"
        yield "reset (1,)", lambda: core.reset(np.zeros(1)), REFUSED, "q0"
        yield "start_at (3,)", lambda: core.start_at(np.zeros(3), x[0]), REFUSED, "q_guess"
        yield "step (2,)", lambda: core.step(np.zeros(2)), REFUSED, "values"
        yield "reachable (4,)", lambda: core.reachable(np.zeros(4)), REFUSED, "values"
        yield "closed_jacobian (0,)", lambda: core.closed_jacobian(np.zeros(0)), REFUSED, "q"
        yield "conditioning (3, 3)", lambda: core.conditioning(np.zeros((3, 3))), REFUSED, "jf"
        yield "locked repeated", lambda: made(locked=(0, 0, 0)), REFUSED, "locked"
        yield "locked out of range", lambda: made(locked=(0, 1, 99)), REFUSED, "locked"
        yield "free out of range", lambda: made(free=tuple(range(3, 14)) + (-1,)), REFUSED, "free"
        yield "q_scale (1,)", lambda: made(q_scale=np.ones(1)), REFUSED, "q_scale"
        yield "jacobian_scale (12,)", lambda: made(jacobian_scale=np.ones(12)), REFUSED, "jacobian_scale"
        yield "free_angles out of range", lambda: made(free_angles=[1000]), REFUSED, "free_angles"
        yield "wrist_xy out of range", lambda: made(wrist_xy=(0, 7)), REFUSED, "wrist_xy"
        yield "max_iterations 0", lambda: made(max_iterations=0), REFUSED, "settings"
    elif group == "kernel.Limb":
        cuts = [(c.model.joint1_id, c.model.joint1_placement.homogeneous, c.model.joint2_id,
                 c.model.joint2_placement.homogeneous) for c in limb.closures]  # fmt: skip
        kl = limb.kernel
        yield "closure_residual (1,)", lambda: kl.closure_residual(np.zeros(1)), REFUSED, "q"
        yield "closure_jacobian (16,)", lambda: kl.closure_jacobian(np.zeros(nq + 1)), REFUSED, "q"
        yield "closure_terms (0,)", lambda: kl.closure_terms(np.zeros(0)), REFUSED, "q"
        yield "twist_jacobian (15, 1)", lambda: kl.twist_jacobian(np.zeros((nq, 1))), REFUSED, "q"
        yield "closure_residual int", lambda: kl.closure_residual(np.zeros(nq, int)), ACCEPTED, ""
        yield "set_cut_placement1 k 2", lambda: kl.copy().set_cut_placement1(2, np.eye(4)), REFUSED, "cut index"
        yield "set_cut_placement1 (3, 3)", lambda: kl.copy().set_cut_placement1(0, np.eye(3)), REFUSED, "placement"
        yield "Limb gravity (2,)", lambda: k.Limb(limb.urdf_text, np.zeros(2), cuts), REFUSED, "gravity"
        yield "Limb one cut", lambda: k.Limb(limb.urdf_text, np.zeros(3), cuts[:1]), REFUSED, "2 loop cuts"
        yield (
            "Limb cut joint 99",
            lambda: k.Limb(limb.urdf_text, np.zeros(3), [(99, *cuts[0][1:]), cuts[1]]),
            (REFUSED),
            "joint",
        )
        bad_cut = (1, np.zeros((3, 4)), 2, np.eye(4))
        yield "Limb cut (3, 4)", lambda: k.Limb(limb.urdf_text, np.zeros(3), [bad_cut] * 2), REFUSED, "placement"
        yield "Limb bad URDF", lambda: k.Limb("<robot name='x'><link", np.zeros(3), cuts), REFUSED, ""
        yield "LimbModel.frame_placement q (1,)", lambda: limb.frame_placement(np.zeros(1), "radius"), REFUSED, "q"
        yield "LimbModel.frame_placement no frame", lambda: limb.frame_placement(q, "nose"), REFUSED, "nose"
    elif group == "kernel functions":
        st = Statics(limb)
        ids, pids = st._wrench_ids, st._placement_ids
        qs, f3 = np.tile(q, (n, 1)), np.zeros((n, 3))

        def tree(**change):
            args = dict(
                limb=limb.kernel, radius_joint=st.radius_joint, r7_BE=st.r7_BE, wrench_joints=ids,
                placement_joints=pids, q=qs, Fd_N=f3, Td7_Nm=f3, velocities=None, accelerations=None, frames=None,
                with_jacobian=True,
            )  # fmt: skip
            args.update(change)
            return k.open_tree(**args)

        yield "open_tree q (N, 14)", lambda: tree(q=np.zeros((n, nq - 1))), REFUSED, "q"
        yield "open_tree Fd_N (N-1, 3)", lambda: tree(Fd_N=np.zeros((n - 1, 3))), REFUSED, "Fd_N"
        yield "open_tree Td7_Nm (N, 2)", lambda: tree(Td7_Nm=np.zeros((n, 2))), REFUSED, "Td7_Nm"
        yield "open_tree velocities (N, 3)", lambda: tree(velocities=np.zeros((n, 3))), REFUSED, "velocities"
        yield "open_tree accelerations (N,)", lambda: tree(accelerations=np.zeros(n)), REFUSED, "accelerations"
        yield "open_tree frames (N+1,)", lambda: tree(frames=np.ones(n + 1, bool)), REFUSED, "frames"
        yield "open_tree r7_BE (2,)", lambda: tree(r7_BE=np.zeros(2)), REFUSED, "r7_BE"
        yield "open_tree radius joint 99", lambda: tree(radius_joint=99), REFUSED, "radius joint"
        yield "open_tree wrench joint 99", lambda: tree(wrench_joints=[99]), REFUSED, "wrench joint"
        yield "open_tree strided q", lambda: tree(q=np.tile(q, (n, 2))[:, ::2]), ACCEPTED, ""
        torque, _, _, jac = tree()
        free, act = tuple(range(12)), (12, 13, 14)
        yield (
            "loop_wrenches jacobian (N, 11, nv)",
            lambda: k.loop_wrenches(jac[:, :11], torque, None, free, act, np.ones((12, 12))),
            REFUSED,
            "jacobian",
        )
        yield (
            "loop_wrenches torque (N-1, nv)",
            lambda: k.loop_wrenches(jac, torque[1:], None, free, act, np.ones((12, 12))),
            REFUSED,
            "torque",
        )
        yield (
            "loop_wrenches generalized_forces (N, 3)",
            lambda: k.loop_wrenches(jac, torque, np.zeros((n, 3)), free, act, np.ones((12, 12))),
            REFUSED,
            "generalized_forces",
        )
        yield (
            "loop_wrenches scale (12,)",
            lambda: k.loop_wrenches(jac, torque, None, free, act, np.ones(12)),
            REFUSED,
            "scale",
        )
        yield (
            "loop_wrenches actuated 99",
            lambda: k.loop_wrenches(jac, torque, None, free, (12, 13, 99), np.ones((12, 12))),
            REFUSED,
            "actuated",
        )
        yield (
            "loop_wrenches nv 2",
            lambda: k.loop_wrenches(np.zeros((n, 12, 2)), np.zeros((n, 2)), None, free, act, np.ones((12, 12))),
            REFUSED,
            "free",
        )
        yield (
            "closed_loop_rates q (N, 3)",
            lambda: k.closed_loop_rates(limb.kernel, act, free, np.zeros((n, 3)), f3, f3),
            REFUSED,
            "q",
        )
        yield (
            "closed_loop_rates locked_velocity (N-1, 3)",
            lambda: k.closed_loop_rates(limb.kernel, act, free, qs, f3[1:], f3),
            REFUSED,
            "locked_velocity",
        )
        yield (
            "closed_loop_rates locked_acceleration (N, 4)",
            lambda: k.closed_loop_rates(limb.kernel, act, free, qs, f3, np.zeros((n, 4))),
            REFUSED,
            "locked_acceleration",
        )
        yield (
            "closed_loop_rates locked 99",
            lambda: k.closed_loop_rates(limb.kernel, (12, 13, 99), free, qs, f3, f3),
            REFUSED,
            "locked",
        )
    elif group == "closure and rates":
        ev = ClosureEvaluator(limb)
        yield "ClosureEvaluator.evaluate (1,)", lambda: ev.evaluate(np.zeros(1)), REFUSED, "q"
        yield "ClosureEvaluator.evaluate jacobian (2,)", lambda: ev.evaluate(np.zeros(2), True), REFUSED, "q"
        yield "twist_jacobian_at complex", lambda: ev.twist_jacobian_at(q.astype(complex)), REFUSED, "q"
        yield "closure_residual (1,)", lambda: closure_residual(limb, np.zeros(1)), REFUSED, "q"
        yield "closure_jacobian strings", lambda: closure_jacobian(limb, np.array(["x"] * nq)), REFUSED, "q"
        yield "closure_residual list", lambda: closure_residual(limb, q.tolist()), ACCEPTED, ""
        rs = RatesSolver(limb, ("r1x", "r1y", "theta11"))
        qs = np.tile(q, (n, 1))
        yield "solve_frames q (N, 3)", lambda: rs.solve_frames(np.zeros((n, 3)), x, x), REFUSED, "q"
        yield "solve_frames velocity (N-1, 3)", lambda: rs.solve_frames(qs, x[1:], x), REFUSED, "locked_velocity"
        yield "solve_frames acceleration (N,)", lambda: rs.solve_frames(qs, x, t), REFUSED, "locked_acceleration"
        yield "RatesSolver.solve q (2, 15)", lambda: rs.solve(qs[:2], x[0], x[0]), REFUSED, "q"
        yield "RatesSolver.solve velocity (2,)", lambda: rs.solve(q, x[0, :2], x[0]), REFUSED, "locked_velocity"
        motion = solve_displacement(limb, x, t)
        yield (
            "solve_rates motion.q cut",
            lambda: solve_rates(limb, dataclasses.replace(motion, q=motion.q[:, :3])),
            (REFUSED),
            "motion.q",
        )
    elif group == "force analyses":
        motion = solve_displacement(limb, x, t)
        f, tq = trial.Fd_N, trial.Td7_Nm
        nv = limb.model.nv
        for name, run in (("three_actuator", three_actuator), ("multi_actuator", multi_actuator)):
            yield f"{name} Fd_N (N-1, 3)", lambda run=run: run(limb, motion, f[1:], tq), REFUSED, "Fd_N"
            yield f"{name} Fd_N (N, 2)", lambda run=run: run(limb, motion, f[:, :2], tq), REFUSED, "Fd_N"
            yield f"{name} Td7_Nm (N,)", lambda run=run: run(limb, motion, f, tq[:, 0]), REFUSED, "Td7_Nm"
            yield f"{name} Fd_N complex", lambda run=run: run(limb, motion, f.astype(complex), tq), REFUSED, "Fd_N"
            yield f"{name} Fd_N strided", lambda run=run: run(limb, motion, np.repeat(f, 2, 0)[::2], tq), ACCEPTED, ""
            yield (
                f"{name} velocities (N, 3)",
                lambda run=run: run(limb, motion, f, tq, velocities=np.zeros((n, 3))),
                REFUSED,
                "velocities",
            )
        yield (
            "three_actuator generalized_forces (N-1, nv)",
            lambda: three_actuator(
                limb,
                motion,
                f,
                tq,
                velocities=np.zeros((n, nv)),
                accelerations=np.zeros((n, nv)),
                generalized_forces=np.zeros((n - 1, nv)),
            ),
            REFUSED,
            "generalized_forces",
        )
        st = Statics(limb)
        yield "Statics.open_tree q (N,)", lambda: st.open_tree(np.zeros(n), f, tq), REFUSED, "q"
        yield (
            "Statics.open_tree frames (N-1,)",
            lambda: st.open_tree(motion.q, f, tq, frames=np.ones(n - 1, bool)),
            (REFUSED),
            "frames",
        )
        yield (
            "open_tree_wrenches out (4, 6)",
            lambda: st.open_tree_wrenches(q, f[0], tq[0], np.zeros((4, 6))),
            (REFUSED),
            "out",
        )
        yield (
            "open_tree_wrenches Fd_N (2,)",
            lambda: st.open_tree_wrenches(q, f[0, :2], tq[0], np.zeros((5, 6))),
            (REFUSED),
            "Fd_N",
        )
        solver = ThreeActuatorSolver(limb)
        yield (
            "ThreeActuatorSolver.solve q (3,)",
            lambda: solver.solve(np.zeros(3), f[0], tq[0], np.zeros((5, 6))),
            (REFUSED),
            "q",
        )
        yield (
            "ThreeActuatorSolver.solve velocity (2,)",
            lambda: solver.solve(q, f[0], tq[0], np.zeros((5, 6)), velocity=np.zeros(2)),
            REFUSED,
            "velocity",
        )
        yield (
            "analyze Fd_N (N-1, 3)",
            lambda: analyze(dataclasses.replace(trial, Fd_N=f[1:]), limb=limb),
            (REFUSED),
            "Fd_N",
        )
        yield "analyze t_s (N-1,)", lambda: analyze(dataclasses.replace(trial, t_s=t[:-1]), limb=limb), REFUSED, ""
    else:
        raise KeyError(group)


GROUPS = [
    "solve_displacement", "DisplacementSolver", "BranchTracker", "kernel.Displacement", "kernel.Limb",
    "kernel functions", "closure and rates", "force analyses",
]  # fmt: skip


def _run_group(group: str) -> None:
    """Run one group's cases, printing one JSON line per case (flushed first, so a crash names its case)."""
    from limbmodel.errors import LimbModelError

    for name, call, expected, word in _cases(group):
        print(json.dumps({"case": name, "started": True}), flush=True)
        try:
            call()
            outcome, message, ours = "ok", "", True
        except Exception as exc:  # the point: report whatever comes out
            outcome, message, ours = type(exc).__name__, str(exc), isinstance(exc, LimbModelError)
        print(json.dumps({"case": name, "expected": expected, "word": word, "outcome": outcome,
                          "message": message[:300], "ours": ours}), flush=True)  # fmt: skip


@pytest.mark.parametrize("group", GROUPS)
def test_bad_arrays_raise_limbmodel_errors_never_crash(group):
    done = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), group], capture_output=True, text=True, timeout=600
    )
    lines = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    results = [r for r in lines if "outcome" in r]
    assert done.returncode == 0, f"exit {done.returncode} in case {lines[-1]['case'] if lines else '?'}: {done.stderr}"
    assert results
    problems = []
    for r in results:
        if r["expected"] == ACCEPTED and r["outcome"] != "ok":
            problems.append(f"{r['case']}: refused with {r['outcome']}: {r['message']}")
        if r["expected"] == REFUSED:
            if r["outcome"] == "ok":
                problems.append(f"{r['case']}: accepted")
            elif not r["ours"]:
                problems.append(f"{r['case']}: {r['outcome']} (not a LimbModelError): {r['message']}")
            elif r["word"] not in r["message"]:
                problems.append(f"{r['case']}: message does not name '{r['word']}': {r['message']}")
    assert not problems, "\n".join(problems)


if __name__ == "__main__":
    _run_group(sys.argv[1])
