"""The dynamic analyses along a measured motion (issue E), checked by physics, not against a reference.

- constrained forward dynamics (KKT of Pinocchio's mass matrix, bias and loop-constraint
  Jacobian/drift) driven by the three-actuator efforts gives back the prescribed q̈;
- power balance: actuator, damper and load power equal d/dt of kinetic + potential energy;
- a trial slowed 100× is static; viscous damping enters the frictionless conditions as −b q̇;
- an independent engine, MuJoCo (no Pinocchio on that path), gives the same dynamic wrenches on a
  brisk trial no analysis here was tuned on: the demo path played 6× faster;
- the dynamic multi-actuator wrenches satisfy each bone's Newton–Euler equations;
- the command line: ``--dynamics`` writes the rates files, and the static output is unchanged.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import physics as ph
import pinocchio as pin
import pytest
from test_cli import DEMO, HEADER, assert_bad_input, assert_status_consistent, read_result, run, write_trial

from limbmodel.errors import InvalidParameterError
from limbmodel.io.files import planned_files
from limbmodel.io.trial import read_trial
from limbmodel.io.writers import write_displacement, write_multi_actuator, write_three_actuator
from limbmodel.model.urdf import shipped_urdf_paths
from limbmodel.names import COORDINATES, DEFAULT_ACTUATORS, TRANSLATIONS
from limbmodel.physics.kinematics import solve_displacement
from limbmodel.physics.sharing import multi_actuator
from limbmodel.physics.statics import three_actuator
from limbmodel.pipeline import analyze
from limbmodel.status import Status

BRISK_SPEEDUP = 6.0
"""The demo path played this many times faster (8.9 s become 1.5 s): inertia matters there."""
SLOWDOWN = 100.0
DAMPING = {"theta4": 0.05, "theta9": 0.02, "hD": 3.0, "theta12": 0.01}
"""Viscous coefficients on frictionless coordinates (N·m·s/rad; N·s/m for hD): large enough to matter."""
JOINTS = ("12", "32", "42", "43", "13")
MUJOCO_ATOL = 1e-5  # N, N·m
MUJOCO_RTOL = 1e-6


@pytest.fixture(scope="module")
def trial():
    return read_trial(DEMO)


@pytest.fixture(scope="module")
def brisk_trial(trial):
    return dataclasses.replace(trial, path=None, t_s=trial.t_s / BRISK_SPEEDUP)


@pytest.fixture(scope="module")
def brisk(brisk_trial):
    return analyze(brisk_trial, dynamics=True, compare_static=True)


@pytest.fixture(scope="module")
def brisk_damped(brisk_trial):
    return analyze(brisk_trial, dynamics=True, damping=DAMPING)


@pytest.fixture(scope="module", params=["frictionless", "damped"])
def case(request, limb, brisk, brisk_damped):
    """(analysis, damping coefficients as (nv,) in Pinocchio order)."""
    result = brisk if request.param == "frictionless" else brisk_damped
    b = np.zeros(limb.model.nv) if result.damping is None else result.damping.vector(limb)
    return result, b


def frame_wrenches(result, k: int) -> np.ndarray:
    """(5, 6) three-actuator wrenches (F, T) of frame k, frame 0."""
    w = result.wrenches
    return np.array([np.concatenate([w.force_N[j][k], w.torque_Nm[j][k]]) for j in w.joints])


def ok_frames(result) -> np.ndarray:
    return np.flatnonzero(result.three[1.0].status == Status.OK)


def load_fext(limb, q: np.ndarray, Fd_N: np.ndarray, Td7_Nm: np.ndarray) -> pin.StdVec_Force:
    """The robot's wrench on the radius as Pinocchio external forces: local frame 7, about J_B."""
    model, data = limb.model, limb.data
    pin.forwardKinematics(model, data, q)
    rj = model.getJointId("theta6")
    f7 = data.oMi[rj].rotation.T @ Fd_N
    fext = pin.StdVec_Force()
    for _ in range(model.njoints):
        fext.append(pin.Force.Zero())
    fext[rj] = pin.Force(f7, Td7_Nm + np.cross(limb.params.r7_BE, f7))
    return fext


# --- the trial is brisk -------------------------------------------------------------------------------------


def stacked(result) -> np.ndarray:
    """(N, joints, 6) wrenches (F, T) of a force result."""
    w = result.wrenches
    return np.stack([np.hstack([w.force_N[j], w.torque_Nm[j]]) for j in w.joints], axis=1)


def test_inertia_changes_the_wrenches_on_the_brisk_trial(brisk):
    """The brisk trial is a real test: inertia changes the three-actuator wrenches by more than 10% of a frame's
    (whole-frame norm; up to 17%), the multi-actuator ones, which share the load, by more than 3%."""
    pairs = ((brisk.three[1.0], brisk.static_three[1.0], 0.10), (brisk.multi[1.0], brisk.static_multi[1.0], 0.03))
    for dynamic, static, least in pairs:
        d, s = stacked(dynamic), stacked(static)
        change = np.linalg.norm(d - s, axis=(1, 2)) / np.linalg.norm(s, axis=(1, 2))
        assert np.nanmax(change) > least, np.nanmax(change)
    assert (brisk.rates.status == Status.OK).all()


# --- forward dynamics -------------------------------------------------------------------------------------


def test_constrained_forward_dynamics_gives_back_the_accelerations(limb, case, brisk_trial):
    """KKT forward dynamics of the closed loops, driven by the efforts (and −b q̇ on the free joints), gives q̈.

    M q̈ + h(q, q̇) = τ + τ_load + Jᵀ λ and J q̈ + J̇ q̇ = 0, with M from crba, h from
    nonLinearEffects, τ_load from rnea with the robot's wrench, and J, J̇ q̇ from Pinocchio's
    FrameAnchor loop-constraint models.
    """
    result, b = case
    model, data = limb.model, limb.data
    three = result.three[1.0]
    act = limb.indices(three.actuators)
    free = limb.other_indices(three.actuators)
    nv = model.nv
    worst = 0.0
    for k in ok_frames(result):
        q, v, a = result.motion.q[k], result.rates.velocity[k], result.rates.acceleration[k]
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        h = pin.nonLinearEffects(model, data, q, v)
        zero = np.zeros(nv)
        tau_load = pin.rnea(model, data, q, v, zero, load_fext(limb, q, brisk_trial.Fd_N[k], brisk_trial.Td7_Nm[k]))
        tau_load = pin.rnea(model, data, q, v, zero) - tau_load  # = J_loadᵀ w_load
        tau = np.zeros(nv)
        tau[act] = three.efforts[k]
        tau[free] = -b[free] * v[free]
        pin.computeJointJacobians(model, data, q)
        pin.forwardKinematics(model, data, q, v, zero)
        jac, drift = [], []
        for c in limb.closures:
            c.model.calc(model, data, c.data)
            jac.append(c.model.jacobian(model, data, c.data))
            drift.append(c.data.constraint_acceleration_error.copy())  # J̇ q̇ at q̈ = 0
        J = np.vstack(jac)
        kkt = np.block([[M, J.T], [J, np.zeros((12, 12))]])
        sol = np.linalg.solve(kkt, np.concatenate([tau + tau_load - h, -np.concatenate(drift)]))
        worst = max(worst, np.abs(sol[:nv] - a).max() / np.abs(a).max())
    assert worst <= 1e-8, worst


# --- energy -----------------------------------------------------------------------------------------------


def test_power_balance_along_the_trial(limb, case, brisk_trial):
    """Σ τ·q̇ (actuators and dampers) + the load's power = d/dt (kinetic + potential energy).

    dE/dt by central differences with step h; the tolerance is the differentiation error,
    estimated by Richardson from the same difference with step 2h (|D_2h − D_h| ≈ 3× the error).
    """
    result, b = case
    model, data = limb.model, limb.data
    three = result.three[1.0]
    q, v = result.motion.q, result.rates.velocity
    act, free = limb.indices(three.actuators), limb.other_indices(three.actuators)
    rj = model.getJointId("theta6")
    n = len(q)
    energy, power = np.zeros(n), np.zeros(n)
    for k in range(n):
        energy[k] = pin.computeKineticEnergy(model, data, q[k], v[k]) + pin.computePotentialEnergy(model, data, q[k])
        pin.forwardKinematics(model, data, q[k], v[k])
        R, twist = data.oMi[rj].rotation, data.v[rj]  # radius: frame 7, about J_B
        v_E = twist.linear + np.cross(twist.angular, limb.params.r7_BE)
        load = (R.T @ brisk_trial.Fd_N[k]) @ v_E + brisk_trial.Td7_Nm[k] @ twist.angular
        power[k] = three.efforts[k] @ v[k][act] - np.sum(b[free] * v[k][free] ** 2) + load
    dt = float(np.diff(brisk_trial.t_s).mean())
    d1 = (energy[2:] - energy[:-2]) / (2 * dt)
    d2 = (energy[4:] - energy[:-4]) / (4 * dt)
    ok = three.status == Status.OK
    inner = ok[1:-1] & ok[2:] & ok[:-2]
    residual = np.abs(d1 - power[1:-1])[inner]
    tol = np.abs(d2 - d1[1:-1])[inner[1:-1]].max()
    assert np.nanmax(np.abs(power)) > 100 * tol  # the balance is not between small numbers
    assert residual.max() <= tol, (residual.max(), tol)
    if b.any():
        assert np.max(np.sum(b * v**2, axis=1)) > 10 * tol  # the dampers' power is visible in the balance


# --- slow motion is statics ---------------------------------------------------------------------------------


def test_slowing_the_time_axis_gives_the_static_wrenches(trial):
    """Played 100× slower, inertia is 1e-4 of the brisk effect: the wrenches are static to 1e-3, frame by frame."""
    slow = dataclasses.replace(trial, path=None, t_s=trial.t_s * SLOWDOWN)
    res = analyze(slow, dynamics=True, compare_static=True)
    for dynamic, static in ((res.three[1.0], res.static_three[1.0]), (res.multi[1.0], res.static_multi[1.0])):
        ok = dynamic.status == Status.OK
        assert ok.sum() > 0.95 * len(ok)
        np.testing.assert_array_equal(dynamic.status, static.status)
        d, s = stacked(dynamic), stacked(static)
        scale = np.abs(s[ok]).max(axis=(1, 2))
        change = np.abs(d[ok] - s[ok]).max(axis=(1, 2)) / scale
        assert change.max() <= 1e-3, change.max()
        assert change.max() > 0  # still a dynamic analysis


# --- damping ------------------------------------------------------------------------------------------------


def test_damping_replaces_zero_in_the_frictionless_conditions(limb, brisk_damped):
    """With coefficients, the joint wrenches' generalized force on each free coordinate is −b q̇ (paper eqs. 9-23)."""
    three = brisk_damped.three[1.0]
    b = brisk_damped.damping.vector(limb)
    largest = 0.0
    for k in ok_frames(brisk_damped)[::4]:
        q, v = brisk_damped.motion.q[k], brisk_damped.rates.velocity[k]
        w = ph.wrenches_from_frame(frame_wrenches(three, k))
        gf = ph.generalized_forces(limb, q, w)
        tol = ph.tolerance(np.abs(frame_wrenches(three, k)).max(), brisk_damped.motion.closure_residual[k])
        for name in COORDINATES:
            if name in DEFAULT_ACTUATORS:
                continue
            expected = -b[limb.index(name)] * v[limb.index(name)]
            largest = max(largest, abs(expected))
            assert abs(gf[name] - expected) <= tol, (k, name, gf[name], expected)
    assert largest > 0.01  # N·m or N: the damping torques are not negligible


def test_zero_damping_is_no_damping_exactly(brisk_trial, brisk):
    zero = analyze(brisk_trial, dynamics=True, damping={"theta4": 0.0, "hD": 0.0})
    for a, b in ((zero.three[1.0], brisk.three[1.0]), (zero.multi[1.0], brisk.multi[1.0])):
        np.testing.assert_array_equal(stacked(a), stacked(b))
    np.testing.assert_array_equal(zero.three[1.0].efforts, brisk.three[1.0].efforts)


def test_damping_leaves_the_multi_actuator_analysis_alone(brisk, brisk_damped):
    """Its unknowns are the joints' total wrenches, damper included: damping adds no equation there."""
    for j in brisk.multi[1.0].wrenches.joints:
        np.testing.assert_array_equal(brisk.multi[1.0].wrenches.force_N[j], brisk_damped.multi[1.0].wrenches.force_N[j])
    assert np.nanmax(np.abs(brisk.three[1.0].efforts - brisk_damped.three[1.0].efforts)) > 1e-3


@pytest.mark.parametrize("options", [{"damping": {"theta4": 0.02}}])  # a low-pass applies to statics too
def test_dynamics_options_without_dynamics_are_refused(trial, options):
    with pytest.raises(InvalidParameterError, match="dynamics"):
        analyze(trial, **options)


# --- an independent engine: MuJoCo --------------------------------------------------------------------------


class MujocoLimb:
    """Three-actuator inverse dynamics of the closed limb from MuJoCo's open tree, loop wrenches in numpy.

    MuJoCo loads the shipped URDF; its compiler gives massless links 1e-6 kg (``boundmass``) and
    1e-10 kg·m² (``boundinertia``), which are set back to 0 here. For a frame (q, q̇, q̈): mj_rne
    gives M q̈ + c + g; mj_jac gives the load's and the two cut frames' Jacobians (weld: relative
    linear and angular velocity at the cut point); the 3 efforts and 12 loop wrenches solve
    ``M q̈ + c + g − J_loadᵀ w − τ_damper = S_act τ + J_cᵀ λ``, with MuJoCo's own dof damping as
    τ_damper (qfrc_passive). The loop wrenches and the load are then applied as ``xfrc_applied``
    (at each body's centre of mass) and mj_rnePostConstraint's ``cfrc_int`` gives every joint's
    reaction, moved to the joint centre.
    """

    CUTS = (("loop1_ground", "loop1_robot"), ("loop2_radius", "loop2_ulna"))
    REPORTED = {"12": ("theta3", 1.0), "32": ("theta4", -1.0), "42": ("theta7", -1.0), "43": ("theta10", 1.0),
                "13": ("theta11", -1.0)}  # fmt: skip
    """Joint ij -> (the MuJoCo joint whose body receives the wrench from its parent, sign to make it F_ij)."""

    def __init__(self, r7_BE: np.ndarray, damping: dict[str, float]):
        m = mujoco.MjModel.from_xml_path(str(shipped_urdf_paths()[0]))
        light = m.body_mass <= 1e-6
        m.body_mass[light] = 0.0
        m.body_inertia[light] = 0.0
        for name, b in damping.items():
            m.dof_damping[m.joint(name).dofadr[0]] = b
        self.m, self.d = m, mujoco.MjData(m)
        self.r7_BE = np.asarray(r7_BE, float)
        self.qadr = {n: m.joint(n).qposadr[0] for n in COORDINATES}
        self.dadr = {n: m.joint(n).dofadr[0] for n in COORDINATES}

    def _vector(self, values: dict[str, float], adr: dict[str, int]) -> np.ndarray:
        out = np.zeros(self.m.nv)
        for name, value in values.items():
            out[adr[name]] = value
        return out

    def _jac(self, body: str, point: np.ndarray) -> np.ndarray:
        jp, jr = np.zeros((3, self.m.nv)), np.zeros((3, self.m.nv))
        mujoco.mj_jac(self.m, self.d, jp, jr, point, self.m.body(body).id)
        return np.vstack([jp, jr])

    def _apply(self, body: str, point: np.ndarray, wrench: np.ndarray) -> None:
        bid = self.m.body(body).id
        self.d.xfrc_applied[bid, :3] += wrench[:3]
        self.d.xfrc_applied[bid, 3:] += wrench[3:] + np.cross(point - self.d.xipos[bid], wrench[:3])

    def solve(self, q, v, a, Fd_N, Td7_Nm, actuators) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(efforts (3,), {joint ij: (F, T) (6,) in the world frame, T about the joint centre}) of one frame."""
        m, d = self.m, self.d
        d.qpos[:] = self._vector(q, self.qadr)
        d.qvel[:] = self._vector(v, self.dadr)
        d.qacc[:] = self._vector(a, self.dadr)
        d.xfrc_applied[:] = 0.0
        for stage in (mujoco.mj_kinematics, mujoco.mj_comPos, mujoco.mj_comVel, mujoco.mj_passive):
            stage(m, d)
        inverse = np.zeros(m.nv)
        mujoco.mj_rne(m, d, 1, inverse)  # M q̈ + c(q, q̇) + g(q)
        radius = m.body("radius").id
        R = d.xmat[radius].reshape(3, 3)
        J_E = d.xpos[radius] + R @ self.r7_BE
        load = np.concatenate([Fd_N, R @ Td7_Nm])
        rhs = inverse - self._jac("radius", J_E).T @ load - d.qfrc_passive
        points = [d.xpos[m.body(b2).id].copy() for _, b2 in self.CUTS]
        Jc = np.vstack([self._jac(b2, p) - self._jac(b1, p) for (b1, b2), p in zip(self.CUTS, points, strict=True)])
        S = np.zeros((m.nv, 3))
        for i, name in enumerate(actuators):
            S[self.dadr[name], i] = 1.0
        x = np.linalg.solve(np.hstack([S, Jc.T]), rhs)
        self._apply("radius", J_E, load)
        for (b1, b2), p, lam in zip(self.CUTS, points, (x[3:9], x[9:]), strict=True):
            self._apply(b2, p, lam)
            self._apply(b1, p, -lam)
        mujoco.mj_rnePostConstraint(m, d)
        out = {}
        for key, (joint, sign) in self.REPORTED.items():
            j = m.joint(joint)
            body = j.bodyid[0]
            ref = d.subtree_com[m.body_rootid[body]]  # cfrc_int: (torque, force), world axes, about this point
            torque, force = d.cfrc_int[body, :3], d.cfrc_int[body, 3:]
            out[key] = sign * np.concatenate([force, torque + np.cross(ref - d.xanchor[j.id], force)])
        return x[:3], out


@pytest.mark.parametrize("damped", [False, True], ids=["frictionless", "damped"])
def test_dynamic_three_actuator_agrees_with_mujoco(limb, damped, brisk, brisk_damped, brisk_trial):
    """Every ok frame of the brisk trial: wrenches and efforts as MuJoCo's within 1e-5 (1e-6 relative when large)."""
    result = brisk_damped if damped else brisk
    engine = MujocoLimb(limb.params.r7_BE, DAMPING if damped else {})
    three = result.three[1.0]
    for k in ok_frames(result):
        q = {n: result.motion.q[k, limb.index(n)] for n in COORDINATES}
        v = {n: result.rates.velocity[k, limb.index(n)] for n in COORDINATES}
        a = {n: result.rates.acceleration[k, limb.index(n)] for n in COORDINATES}
        efforts, wrenches = engine.solve(q, v, a, brisk_trial.Fd_N[k], brisk_trial.Td7_Nm[k], three.actuators)
        mine = frame_wrenches(three, k)
        theirs = np.array([wrenches[j] for j in JOINTS])
        tol = np.maximum(MUJOCO_ATOL, MUJOCO_RTOL * np.abs(theirs))
        assert np.all(np.abs(mine - theirs) <= tol), (k, np.abs(mine - theirs).max())
        assert np.all(np.abs(three.efforts[k] - efforts) <= np.maximum(MUJOCO_ATOL, MUJOCO_RTOL * np.abs(efforts)))
    assert len(ok_frames(result)) > 0.95 * len(three.status)


# --- multi-actuator Newton–Euler ----------------------------------------------------------------------------


def test_dynamic_multi_actuator_satisfies_newton_euler(limb, brisk, brisk_trial):
    """Each bone: Σ wrenches (joints, gravity, the robot's load) = its rate of momentum, to 1e-9 N and N·m."""
    multi = brisk.multi[1.0]
    for k in np.flatnonzero(multi.status == Status.OK)[::3]:
        q, v, a = brisk.motion.q[k], brisk.rates.velocity[k], brisk.rates.acceleration[k]
        w = {j: (multi.wrenches.force_N[j][k], multi.wrenches.torque_Nm[j][k]) for j in multi.wrenches.joints}
        residuals = ph.equilibrium_residuals(limb, q, w, brisk_trial.Fd_N[k], brisk_trial.Td7_Nm[k])
        expected = ph.inertial_wrenches(limb, q, v, a)
        for key, res in residuals.items():
            assert np.abs(res - expected[key]).max() <= 1e-9, (k, key, res - expected[key])


# --- failed frames ------------------------------------------------------------------------------------------


def test_frames_without_rates_keep_their_status_in_the_force_results(trial):
    """A frame the displacement cannot solve leaves a 2-frame run before it: too short for the spline."""
    rows = slice(0, 30)
    r1 = trial.r1_m[rows].copy()
    r1[2, 0] = 5.0  # 5 m away: no posture reaches it
    broken = dataclasses.replace(
        trial, path=None, t_s=trial.t_s[rows], r1_m=r1, theta11_rad=trial.theta11_rad[rows],
        Fd_N=trial.Fd_N[rows], Td7_Nm=trial.Td7_Nm[rows],
    )  # fmt: skip
    res = analyze(broken, dynamics=True)
    assert res.motion.status[2] != Status.OK
    assert list(res.rates.status[:2]) == [Status.SHORT_RUN] * 2
    for r in (res.three[1.0], res.multi[1.0]):
        assert list(r.status[:3]) == [Status.SHORT_RUN, Status.SHORT_RUN, res.motion.status[2]]
        assert (r.status[3:] == Status.OK).all()
        for j in r.wrenches.joints:
            assert np.isnan(r.wrenches.force_N[j][:3]).all() and np.isnan(r.wrenches.torque_Nm[j][:3]).all()
            assert np.isfinite(r.wrenches.force_N[j][3:]).all()
    assert res.failed_frames() == 3


# --- the command line ---------------------------------------------------------------------------------------

SLICE = 80


@pytest.fixture(scope="module")
def small_trial(tmp_path_factory) -> Path:
    from test_cli import DEMO_DATA

    return write_trial(tmp_path_factory.mktemp("trial") / "small.csv", DEMO_DATA[:SLICE], HEADER)


def rate_columns(suffix: str) -> list[str]:
    return [f"{c}_{'mm' if c in TRANSLATIONS else 'deg'}_{suffix}" for c in COORDINATES]


def test_cli_dynamics_writes_the_rates_files(limb, small_trial, tmp_path, capsys):
    out = tmp_path / "out"
    res = run(["analyze", small_trial, "--out", out, "--dynamics", "--quiet"], capsys)
    assert res.code == 0, res.err
    assert sorted(p.name for p in out.iterdir()) == sorted([*planned_files([1.0], dynamics=True), "run.json"])
    expected = analyze(read_trial(small_trial), dynamics=True)
    for name, suffix, residual, values in (
        ("velocities.csv", "s", "velocity_residual", expected.rates.velocity),
        ("accelerations.csv", "s2", "acceleration_residual", expected.rates.acceleration),
    ):
        header, body = read_result(out / name)
        assert header == ["t_s", *rate_columns(suffix), residual, "status"]
        assert len(body) == SLICE and all(r["status"] == "ok" for r in body)
        got = np.array([[float(r[c]) for c in rate_columns(suffix)] for r in body])
        want = np.column_stack(
            [values[:, limb.index(c)] * (1e3 if c in TRANSLATIONS else 180 / np.pi) for c in COORDINATES]
        )
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-8 + 1e-12 * np.abs(want).max())
        assert_status_consistent(out / "forces_three_actuator.csv")


def test_cli_static_output_is_the_static_code_path_byte_for_byte(limb, small_trial, tmp_path, capsys):
    """Without --dynamics the files are those of the static functions called directly, byte for byte."""
    out = tmp_path / "static"
    assert run(["analyze", small_trial, "--out", out, "--quiet"], capsys).code == 0
    trial = read_trial(small_trial)
    limb = limb.at_r1z(trial.r1z_m)
    motion = solve_displacement(limb, trial.inputs, trial.t_s)
    direct = tmp_path / "direct"
    direct.mkdir()
    write_displacement(direct / "displacement.csv", motion)
    write_three_actuator(direct / "forces_three_actuator.csv", three_actuator(limb, motion, trial.Fd_N, trial.Td7_Nm))
    write_multi_actuator(direct / "forces_multi_actuator.csv", multi_actuator(limb, motion, trial.Fd_N, trial.Td7_Nm))
    assert sorted(p.name for p in out.iterdir()) == sorted([*(p.name for p in direct.iterdir()), "run.json"])
    for p in direct.iterdir():
        assert (out / p.name).read_bytes() == p.read_bytes(), p.name
    dynamic = tmp_path / "dynamic"
    assert run(["analyze", small_trial, "--out", dynamic, "--dynamics", "--quiet"], capsys).code == 0
    assert (dynamic / "displacement.csv").read_bytes() == (out / "displacement.csv").read_bytes()
    assert (dynamic / "forces_three_actuator.csv").read_bytes() != (out / "forces_three_actuator.csv").read_bytes()


@pytest.mark.slow
def test_cli_dynamics_with_plots_writes_the_comparison(small_trial, tmp_path, capsys):
    out = tmp_path / "plots"
    res = run(["analyze", small_trial, "--out", out, "--dynamics", "--plots", "--damping", "theta4=0.02",
               "--lowpass-hz", "8", "--quiet"], capsys)  # fmt: skip
    assert res.code == 0, res.err
    png = out / "compare_static_vs_dynamic.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("options", "needles"),
    [
        (["--damping", "theta4=0.02"], ("damping", "--dynamics")),
        (["--dynamics", "--damping", "theta99=1"], ("theta99", "theta4")),
        (["--dynamics", "--damping", "theta4=-1"], ("theta4", ">= 0")),
        (["--dynamics", "--lowpass-hz", "60"], ("lowpass_hz", "Nyquist")),
        (["--dynamics", "--lowpass-hz", "0"], ("lowpass_hz", "> 0")),
    ],
)
def test_cli_bad_dynamics_options_exit_2(options, needles, small_trial, tmp_path, capsys):
    out = tmp_path / "bad"
    res = run(["analyze", small_trial, "--out", out, "--quiet", *options], capsys)
    assert_bad_input(res, needles)


def test_report_says_whether_the_analysis_was_dynamic(brisk_damped):
    """report.md names the mode: quasi-static, or dynamic with its rates' filter and damping."""
    from limbmodel.report.markdown import render_report

    line = next(s for s in render_report(brisk_damped).splitlines() if s.startswith("- analysis:"))
    assert line.startswith("- analysis: dynamic (Newton–Euler") and "damping theta" in line
    assert f"rates ok on {int(brisk_damped.rates.ok.sum())}/{len(brisk_damped.rates)} frames" in line
    static = dataclasses.replace(brisk_damped, rates=None, damping=None)
    assert "- analysis: quasi-static (no inertia, frictionless joints)" in render_report(static).splitlines()
