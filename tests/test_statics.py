"""Three-actuator force analysis (docs/conventions.md): golden values, equilibrium, frictionless joints, virtual work.

The physics is checked against equations written out independently in ``independent.py``, evaluated
at Pinocchio's configurations by ``physics.py``.
Generalized-force sign convention (that of ``pinocchio.rnea`` and of the reported efforts):
tau_i is the generalized force the parent side of coordinate i's joint exerts on the child side,
so that tau_i = dV/dq_i along the closed-loop motion with the other two actuators locked, where
V = -sum_i m_i g·c_i - F_d·J_E - T_d0·phi is the potential of gravity and of the robot load
(F_d and T_d0 = R_0_7 T_d7 held constant in frame 0, phi the rotation of the radius).
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import warnings

import independent as ind
import numpy as np
import physics as ph
import pinocchio as pin
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.linalg import null_space

from limbmodel import cli
from limbmodel.errors import InvalidParameterError, UnknownCoordinateError
from limbmodel.io.demo import demo_trial_path
from limbmodel.io.trial import Trial, read_trial
from limbmodel.model.limb import LimbModel, load
from limbmodel.names import COORDINATES, DEFAULT_ACTUATORS, DEFAULT_SINGULAR_COND, THREE_ACTUATOR_JOINTS, TRANSLATIONS
from limbmodel.physics.closure import ClosureEvaluator, closure_jacobian, closure_residual
from limbmodel.physics.kinematics import DisplacementSolver, SolverSettings, solve_displacement
from limbmodel.physics.statics import WORKING_PRECISION_COND, ThreeActuatorSolver, three_actuator
from limbmodel.pipeline import analyze
from limbmodel.status import Status

N_DEMO = 889
TOL = ph.TOL  # N, N·m
COLUMNS = ind.wrench_columns()
SUBSETS = list(itertools.combinations(COORDINATES, 3))
SINGULAR_TIMES_S = (4.94, 8.38)
SINGULAR_THETA11_DEG = -69.2

frames = st.integers(0, N_DEMO - 1)
loads = st.lists(st.floats(-20.0, 20.0), min_size=6, max_size=6).map(lambda v: (np.array(v[:3]), np.array(v[3:]) / 10))
offsets = st.tuples(st.floats(-0.02, 0.02), st.floats(-0.02, 0.02), st.floats(-0.2, 0.2))


def result_columns(result) -> dict[str, np.ndarray]:
    """{'F12x_N': (N,), ...} from a result's wrenches."""
    out = {}
    for j in result.wrenches.joints:
        for kind, arr in (("F", result.wrenches.force_N[j]), ("T", result.wrenches.torque_Nm[j])):
            for a, ax in enumerate("xyz"):
                out[f"{kind}{j}{ax}_{'N' if kind == 'F' else 'Nm'}"] = arr[:, a]
    return out


def stacked(result) -> np.ndarray:
    """(N, 30) wrench matrix of a result, spec column order."""
    cols = result_columns(result)
    return np.column_stack([cols[c] for c in COLUMNS])


@pytest.fixture(scope="module")
def default_result(limb, demo_motion, demo_trial):
    return three_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm)


def solve_frame(limb, q, Fd, Td7, actuators=DEFAULT_ACTUATORS):
    """(efforts, wrenches dict, cond, solver, lam) from ThreeActuatorSolver at one configuration."""
    solver = ThreeActuatorSolver(limb, actuators)
    out = np.zeros((len(THREE_ACTUATOR_JOINTS), 6))
    eff, lam, cond, _ = solver.solve(q, np.asarray(Fd, float), np.asarray(Td7, float), out)
    return eff, ph.wrenches_from_frame(out, THREE_ACTUATOR_JOINTS), cond, solver, lam


def check_frictionless(limb, q, w, actuators, efforts, closure=0.0):
    """The paper's eqs. (9)-(23): zero generalized force on the 12 free coordinates, the efforts on the actuated."""
    assert all(np.all(np.isfinite(np.concatenate(v))) for v in w.values()), w
    gf = ph.generalized_forces(limb, q, w)
    mag = max(float(np.max(np.abs(np.concatenate(v)))) for v in w.values())
    tol = ph.tolerance(mag, closure)
    free = {n: gf[n] for n in COORDINATES if n not in actuators}
    assert len(free) == 12
    bad = {n: v for n, v in free.items() if abs(v) > tol}
    assert not bad, f"non-zero generalized force on frictionless coordinates {bad} (tol {tol:.1e})"
    for name, e in zip(actuators, efforts, strict=True):
        assert abs(gf[name] - e) <= tol, (name, gf[name], e)


# --- golden values ---------------------------------------------------------------------------


def test_golden_three_actuator_ok_frames(default_result, reference):
    ref = reference["forces_three_actuator"]
    assert len(ref) == N_DEMO == len(default_result.t_s)
    np.testing.assert_allclose(default_result.t_s, ref["t_s"], atol=1e-9)
    ok = default_result.status == "ok"
    assert ok.sum() > 0.95 * N_DEMO
    cols = result_columns(default_result)
    assert set(cols) == set(COLUMNS)
    for c in COLUMNS:
        err = np.abs(cols[c][ok] - ref[c][ok])
        assert np.all(np.isfinite(cols[c][ok])), c
        assert err.max() <= 1e-6, f"{c}: max error {err.max():.3e} at t={ref['t_s'][ok][err.argmax()]}"


def test_golden_ill_conditioned_frames_solved_directly(limb, demo_motion, demo_trial, default_result, reference):
    """Frames flagged singular (NaN by design), and every frame near the singularity, solved one by one."""
    ref = reference["forces_three_actuator"]
    near = np.flatnonzero(default_result.singular | (default_result.cond > 0.5 * DEFAULT_SINGULAR_COND))
    assert len(near) >= 4, "expected ill-conditioned frames near t = 4.94 s and 8.38 s"
    solver = ThreeActuatorSolver(limb)
    out = np.zeros((5, 6))
    for k in near:
        solver.solve(demo_motion.q[k], demo_trial.Fd_N[k], demo_trial.Td7_Nm[k], out)
        mine = out.reshape(-1)  # joint-major, F then T: the files' column order
        theirs = np.array([ref[c][k] for c in COLUMNS])
        scale = np.abs(theirs).max()
        assert np.abs(mine - theirs).max() <= 1e-6 * scale, (k, np.abs(mine - theirs).max(), scale)


def test_singularity_is_flagged_at_theta11_minus_69(default_result, demo_motion):
    """The conventions: the demo trial's singularity (theta11 ≈ -69.2°, t ≈ 4.94 s, 8.38 s) is detected and flagged."""
    r = default_result
    for t0 in SINGULAR_TIMES_S:
        window = np.abs(r.t_s - t0) <= 0.015
        assert r.singular[window].any(), (
            f"no frame flagged singular near t={t0} s; cond there {r.cond[window]} "
            f"(threshold {r.singular_cond:.0e}), |F32z| {np.abs(r.wrenches.force_N['32'][window, 2])}"
        )
    flagged = r.singular
    assert np.all(r.status[flagged] == Status.SINGULAR)
    assert np.all(r.cond[flagged] > r.singular_cond)
    assert np.all(np.abs(np.rad2deg(demo_motion["theta11"][flagged]) - SINGULAR_THETA11_DEG) < 2.0)
    assert np.all(np.isnan(stacked(r)[flagged])) and np.all(np.isnan(r.efforts[flagged]))
    # No frame left unflagged carries the blown-up values.
    ok = r.status == "ok"
    frame_max = np.abs(stacked(r)[ok]).max(axis=1)
    typical = np.median(frame_max)
    assert frame_max.max() < 20 * typical, (frame_max.max(), typical, r.t_s[ok][frame_max.argmax()])


def test_singular_flagging_mechanics(limb, demo_motion, demo_trial, default_result):
    """With a threshold the demo trial reaches, exactly the frames above it are flagged and blanked."""
    threshold = 3 * DEFAULT_SINGULAR_COND
    r = three_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, singular_cond=threshold)
    np.testing.assert_allclose(r.cond, default_result.cond, rtol=1e-9)
    flagged = r.cond > threshold
    assert flagged.sum() >= 2
    np.testing.assert_array_equal(r.singular, flagged)
    np.testing.assert_array_equal(r.status == Status.SINGULAR, flagged)
    assert np.all(np.isnan(stacked(r)[flagged])) and np.all(np.isnan(r.efforts[flagged]))
    assert np.all(np.isfinite(stacked(r)[~flagged])) and np.all(np.isfinite(r.efforts[~flagged]))
    ts = r.t_s[flagged]
    assert np.all(np.min(np.abs(ts[:, None] - np.array(SINGULAR_TIMES_S)[None, :]), axis=1) <= 0.02), ts
    for t0 in SINGULAR_TIMES_S:
        assert np.any(np.abs(ts - t0) <= 0.02), (t0, ts)
    assert np.all(np.abs(np.rad2deg(demo_motion["theta11"][flagged]) - SINGULAR_THETA11_DEG) < 1.0)
    # Frames unflagged under both thresholds are unchanged by it.
    both = ~flagged & (default_result.status == "ok")
    assert both.sum() > 0.95 * N_DEMO
    np.testing.assert_array_equal(stacked(r)[both], stacked(default_result)[both])


# --- equilibrium (the paper's eqs. 3-8) ---------------------------------------------------------------


def test_masses_are_the_papers(limb):
    p = limb.params
    assert p.m2_kg == pytest.approx(2.1, abs=1e-12)
    assert p.m3_kg == pytest.approx(0.6, abs=1e-12)
    assert p.m4_kg == pytest.approx(0.6, abs=1e-12)
    np.testing.assert_allclose(p.gravity, [0.0, 0.0, -9.81])


def test_equilibrium_every_demo_frame(limb, demo_motion, demo_trial, default_result):
    ok = np.flatnonzero(default_result.status == "ok")
    x = stacked(default_result)
    worst = 0.0
    for k in ok:
        w = ph.wrenches_from_frame(x[k].reshape(5, 6))
        res = ph.max_equilibrium_residual(limb, demo_motion.q[k], w, demo_trial.Fd_N[k], demo_trial.Td7_Nm[k])
        mag = np.abs(x[k]).max()
        assert res <= ph.tolerance(mag, demo_motion.closure_residual[k]), (k, res)
        worst = max(worst, res)
    assert worst > 0.0  # the residuals are really computed


@settings(deadline=None, max_examples=20)
@given(k=frames, d=offsets, load=loads)
def test_equilibrium_random_closed_configurations(limb, demo_motion, k, d, load):
    q = ph.perturbed_configuration(limb, demo_motion.q[k], d)
    assume(q is not None)
    Fd, Td7 = load
    eff, w, cond, _, _ = solve_frame(limb, q, Fd, Td7)
    assume(cond < DEFAULT_SINGULAR_COND)
    mag = max(float(np.max(np.abs(np.concatenate(v)))) for v in w.values())
    res = ph.equilibrium_residuals(limb, q, w, Fd, Td7)
    for body, r in res.items():
        assert np.max(np.abs(r)) <= ph.tolerance(mag), (body, r)
    check_frictionless(limb, q, w, DEFAULT_ACTUATORS, eff)
    assert np.max(np.abs(w["32"][1])) <= ph.tolerance(mag)  # T32 = 0 for the shoulder actuators


# --- frictionless joints (the paper's eqs. 9-23) -----------------------------------------------------


def test_frictionless_default_actuators_demo(limb, demo_motion, demo_trial, default_result):
    ok = np.flatnonzero(default_result.status == "ok")
    x = stacked(default_result)
    for k in ok[::4]:
        w = ph.wrenches_from_frame(x[k].reshape(5, 6))
        check_frictionless(
            limb, demo_motion.q[k], w, DEFAULT_ACTUATORS, default_result.efforts[k], demo_motion.closure_residual[k]
        )


def test_frictionless_axes_pass_through_joint_centres(limb, demo_motion):
    """The axes of the paper's eqs. (9)-(23): every axis through its joint centre, theta9's through J_Du."""
    q = demo_motion.q[300]
    G = ph.pose(limb, q)
    axes = ph.coordinate_axes(limb, q)
    for name, (joint, _) in ind.COORDINATE_JOINT.items():
        point, lin, ang = axes[name]
        assert np.linalg.norm(lin) + np.linalg.norm(ang) == pytest.approx(1.0, abs=1e-12)
        if np.linalg.norm(ang) > 0.5:  # revolute: the axis line contains the joint centre
            expected = G.Du if name == "theta9" else getattr(G, ind.MOMENT_POINT[joint])
            assert np.linalg.norm(np.cross(point - expected, ang)) < 1e-9, name  # closed to 1e-10
    # Loop 1: frame 10 parallel to frame 0, so the r1x, r1y slides run along -X0, -Y0 (the chain's direction).
    np.testing.assert_allclose(axes["r1x"][1], [-1, 0, 0], atol=1e-10)
    np.testing.assert_allclose(axes["r1y"][1], [0, -1, 0], atol=1e-10)
    np.testing.assert_allclose(axes["theta1"][2], [0, 0, 1], atol=1e-12)


@settings(deadline=None, max_examples=20)
@given(subset=st.sampled_from(SUBSETS), k=frames, load=loads)
def test_frictionless_random_actuator_sets(limb, demo_motion, subset, k, load):
    q = demo_motion.q[k]
    Fd, Td7 = load
    eff, w, cond, _, _ = solve_frame(limb, q, Fd, Td7, subset)
    if cond > DEFAULT_SINGULAR_COND:
        # Such a frame is flagged and blanked by the analysis, without raising.
        r = three_actuator(limb, ph.sub_motion(demo_motion, [k]), Fd[None], Td7[None], actuators=subset)
        assert r.singular[0] and r.status[0] == Status.SINGULAR
        assert np.all(np.isnan(stacked(r))) and np.all(np.isnan(r.efforts))
        return
    closure = demo_motion.closure_residual[k]
    check_frictionless(limb, q, w, subset, eff, closure)
    mag = max(float(np.max(np.abs(np.concatenate(v)))) for v in w.values())
    assert ph.max_equilibrium_residual(limb, q, w, Fd, Td7) <= ph.tolerance(mag, closure)


@pytest.mark.parametrize("actuators", [DEFAULT_ACTUATORS, ("r1x", "r1y", "theta11"), ("theta12", "hD", "theta7")])
def test_rnea_efforts_vanish_on_free_coordinates(limb, demo_motion, demo_trial, actuators):
    """rnea with the solved loop wrenches as external forces leaves tau = 0 off the actuators."""
    out = np.zeros((5, 6))
    for k in range(0, N_DEMO, 37):
        eff, w, cond, solver, lam = solve_frame(
            limb, demo_motion.q[k], demo_trial.Fd_N[k], demo_trial.Td7_Nm[k], actuators
        )
        assert cond < DEFAULT_SINGULAR_COND
        rnea = ph.LoopWrenchRnea(limb)
        rnea.update(demo_motion.q[k], demo_trial.Fd_N[k], demo_trial.Td7_Nm[k])
        tau = rnea.joint_wrenches(demo_motion.q[k], lam, out)
        mag = np.abs(out).max()
        assert np.abs(tau[solver.free_idx]).max() <= ph.tolerance(mag), (k, tau[solver.free_idx])
        np.testing.assert_allclose(tau[solver.act_idx], eff, atol=1e-12)


# --- virtual work ------------------------------------------------------------------------------


def virtual_work_efforts(limb, q, Fd, Td7, actuators, h=1e-6):
    """dV/dq_i along the closed motion with the other two actuators locked, by finite differences.

    Central differences of V over closure solves at ±h, ±2h, ±4h, Richardson-extrapolated twice
    (from h, 2h and from 2h, 4h). Returns (estimate, spread between the two extrapolations), or
    None if a perturbed closure does not solve (a turning point of the constrained motion nearby).
    """
    solver = DisplacementSolver(limb, actuators, SolverSettings(tolerance=1e-13))
    idx = limb.indices(actuators)
    Td0 = ph.pose(limb, q).R07 @ Td7

    def central(i, step):
        v, rot = [], []
        for s in (1.0, -1.0):
            locked = q[idx].copy()
            locked[i] += s * step
            sol = solver.solve(q, locked)
            if sol.status != "ok":
                return None
            vi, ri = ph.potential_terms(limb, sol.q, Fd)
            v.append(vi)
            rot.append(ri)
        dphi = pin.log3(rot[0] @ rot[1].T)  # small rotation of the radius, frame 0
        return (v[0] - v[1] - Td0 @ dphi) / (2 * step)

    fine, coarse = [], []
    for i in range(3):
        d = [central(i, m * h) for m in (1, 2, 4)]
        if any(x is None for x in d):
            return None
        fine.append((4 * d[0] - d[1]) / 3)
        coarse.append((4 * d[1] - d[2]) / 3)
    fine = np.array(fine)
    return fine, float(np.abs(fine - np.array(coarse)).max())


def efforts_tolerance(eff) -> float:
    return 1e-6 * float(np.abs(eff).max()) + 1e-8


@pytest.mark.parametrize("k", [0, 150, 300, 450, 600, 750, 888])
def test_virtual_work_default_actuators(limb, demo_motion, demo_trial, default_result, k):
    q, Fd, Td7 = demo_motion.q[k], demo_trial.Fd_N[k], demo_trial.Td7_Nm[k]
    eff = default_result.efforts[k]
    fd = virtual_work_efforts(limb, q, Fd, Td7, DEFAULT_ACTUATORS)
    assert fd is not None
    estimate, spread = fd
    assert spread <= 0.1 * efforts_tolerance(eff)  # the finite differences have converged
    assert np.abs(eff - estimate).max() <= efforts_tolerance(eff), (eff, estimate)


@settings(deadline=None, max_examples=15)
@given(subset=st.sampled_from(SUBSETS), k=frames, load=loads)
def test_virtual_work_random_actuator_sets(limb, demo_motion, subset, k, load):
    q = demo_motion.q[k]
    Fd, Td7 = load
    eff, _, cond, _, _ = solve_frame(limb, q, Fd, Td7, subset)
    assume(cond < DEFAULT_SINGULAR_COND)  # away from the singularities of this actuator set
    fd = virtual_work_efforts(limb, q, Fd, Td7, subset)
    assume(fd is not None)
    estimate, spread = fd
    # Near a turning point of the constrained motion the differences converge slowly: skip those.
    assume(spread <= 0.1 * efforts_tolerance(eff))
    assert np.abs(eff - estimate).max() <= efforts_tolerance(eff), (subset, eff, estimate)


# --- the paper's findings and bad inputs -------------------------------------------------------


@pytest.mark.parametrize("k", [1.0, 1.5, 2.0])
def test_T32_vanishes_for_shoulder_actuators(limb, demo_motion, demo_trial, k):
    r = three_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, load_scale=k)
    ok = r.status == "ok"
    assert ok.sum() > 0.95 * N_DEMO
    assert np.abs(r.wrenches.torque_Nm["32"][ok]).max() <= TOL
    assert np.abs(r.wrenches.force_N["32"][ok]).max() > 10.0  # the elbow still carries load


def test_forces_affine_not_proportional_in_load_scale(limb, demo_motion, demo_trial):
    res = {
        k: three_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, load_scale=k)
        for k in (0.0, 1.0, 1.5, 2.0)
    }
    x = {k: stacked(r) for k, r in res.items()}
    good = np.all([r.status == "ok" for r in res.values()], axis=0) & (res[1.0].cond < DEFAULT_SINGULAR_COND)
    assert good.sum() > 0.9 * N_DEMO
    scale = 1.0 + np.abs(x[2.0][good])
    # Affine: x(1.5) is the mean of x(1) and x(2); x(2) - 2 x(1) is minus the gravity-only forces x(0).
    assert np.max(np.abs(x[1.5][good] - 0.5 * (x[1.0][good] + x[2.0][good])) / scale) <= 1e-10
    assert np.max(np.abs(x[2.0][good] - 2 * x[1.0][good] + x[0.0][good]) / scale) <= 1e-10
    # Not proportional: F32 at k = 2 is far from twice F32 at k = 1 (gravity is not scaled).
    f32 = {k: r.wrenches.force_N["32"][good] for k, r in res.items()}
    gap = np.linalg.norm(f32[2.0] - 2 * f32[1.0], axis=1)
    assert gap.min() > 0.5, gap.min()  # > 1e9 times the round-off of the affine identities above
    assert np.abs(x[2.0][good] - 2 * x[1.0][good]).max() > 10.0


def test_unknown_actuator_lists_valid_names(limb, demo_motion, demo_trial):
    with pytest.raises(UnknownCoordinateError) as e:
        three_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, actuators=("theta1", "elbow", "theta3"))
    assert "elbow" in str(e.value)
    assert all(n in str(e.value) for n in COORDINATES)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"actuators": ("theta1", "theta1", "theta3")},
        {"actuators": ("theta1", "theta2")},
        {"load_scale": -1.0},
        {"load_scale": float("nan")},
        {"singular_cond": 0.5},
    ],
)
def test_bad_parameters_raise(limb, demo_motion, demo_trial, kwargs):
    with pytest.raises(InvalidParameterError):
        three_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, **kwargs)


def test_structurally_singular_actuator_set(limb, demo_motion, demo_trial):
    """theta4-6 locked: loop 2 (2 internal DOF) is over-locked, so the frictionless system is rank-deficient."""
    actuators = ("theta4", "theta5", "theta6")
    for k in (0, 444, 888):
        jac = closure_jacobian(limb, demo_motion.q[k])
        free = [limb.index(n) for n in COORDINATES if n not in actuators]
        sv = np.linalg.svd(jac[:, free], compute_uv=False)
        assert sv[-1] < 1e-12 * sv[0], sv
    r = three_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, actuators=actuators)
    assert np.all(r.singular)
    assert np.all(r.status == Status.SINGULAR)
    assert np.all(r.cond > DEFAULT_SINGULAR_COND)
    assert np.all(np.isnan(stacked(r))) and np.all(np.isnan(r.efforts))
    assert r.actuators == actuators


# --- the singularity measure: dimensionless, and never 'ok' on non-finite numbers -------------

DEMO_SINGULAR_TIMES_S = np.round(np.r_[np.arange(4.91, 4.975, 0.01), np.arange(8.35, 8.415, 0.01)], 2)
MM = 1e3  # millimetres per metre


def test_default_threshold_flags_the_demo_singularity_and_nothing_else(default_result, reference):
    """At DEFAULT_SINGULAR_COND exactly the 14 frames t = 4.91-4.97 s, 8.35-8.41 s are flagged (conventions)."""
    r = default_result
    np.testing.assert_array_equal(np.round(r.t_s[r.singular], 2), DEMO_SINGULAR_TIMES_S)
    ref = np.column_stack([reference["forces_three_actuator"][c] for c in COLUMNS])
    assert np.abs(ref[r.singular]).max() == pytest.approx(7253, abs=1)  # the reference's blown-up wrenches
    ordinary = ~r.singular
    assert np.median(r.cond[ordinary]) < 0.1 * DEFAULT_SINGULAR_COND  # ordinary frames are far from it
    assert np.all(np.isfinite(r.cond_si)) and np.all(r.cond_si > r.cond)  # the raw SI number, larger here


@pytest.mark.parametrize("actuators", [DEFAULT_ACTUATORS, ("theta12", "hD", "r1x")])
def test_cond_is_the_condition_number_in_humerus_lengths(limb, demo_motion, actuators):
    """cond, cond_si against numpy: the 1-norm condition numbers of J_fᵀ with lengths in units of |³r_AB|, and in m."""
    L = np.linalg.norm(limb.params.r3_AB)
    free = limb.other_indices(actuators)  # the solver's columns, in q's order
    prismatic = np.isin(free, limb.indices(sorted(TRANSLATIONS)))
    assert prismatic.sum() == len(TRANSLATIONS - set(actuators))
    solver = ThreeActuatorSolver(limb, actuators)
    for k in (0, 300, 493):
        q = demo_motion.q[k]
        jf = ClosureEvaluator(limb).twist_jacobian_at(q)[:, free]
        scaled = jf.copy()
        scaled[[0, 1, 2, 6, 7, 8], :] /= L  # translational rows: m/rad -> humerus lengths per rad
        scaled[:, prismatic] *= L  # prismatic columns: per m -> per humerus length
        cond, cond_si = solver.solve(q, np.zeros(3), np.zeros(3), np.zeros((5, 6)))[2:]
        assert cond == pytest.approx(np.linalg.cond(scaled.T, 1), rel=1e-9)
        assert cond_si == pytest.approx(np.linalg.cond(jf.T, 1), rel=1e-9)


def _millimetre_params(params):
    """The same limb with every length in mm (mass in kg, time in s): r* vectors x1000, gravity in mm/s²."""
    scaled = {
        f.name: getattr(params, f.name) * MM
        for f in dataclasses.fields(params)
        if f.name[:1] == "r" and f.name[1:2].isdigit()
    }
    assert len(scaled) == 8, sorted(scaled)
    return dataclasses.replace(params, **scaled, gravity_m_s2=params.gravity_m_s2 * MM)


def test_singular_flags_do_not_depend_on_the_length_unit(limb, demo_motion, demo_trial, default_result):
    """The whole analysis in mm (kg, s): identical flags and dimensionless cond; wrenches in kg·mm/s², kg·mm²/s²."""
    limb_mm = LimbModel(_millimetre_params(limb.params))
    q_mm = demo_motion.q.copy()
    translations = limb.indices(sorted(TRANSLATIONS))
    q_mm[:, translations] *= MM
    motion_mm = dataclasses.replace(demo_motion, q=q_mm, r1z_m=demo_motion.r1z_m * MM)
    force, torque = MM, MM * MM  # 1 N = 1e3 kg·mm/s², 1 N·m = 1e6 kg·mm²/s²
    r = three_actuator(limb_mm, motion_mm, demo_trial.Fd_N * force, demo_trial.Td7_Nm * torque)
    np.testing.assert_array_equal(r.singular, default_result.singular)
    np.testing.assert_array_equal(r.status, default_result.status)
    np.testing.assert_allclose(r.cond, default_result.cond, rtol=1e-9)
    assert np.all(r.cond_si > 100 * default_result.cond_si)  # the raw measure does depend on the unit
    ok = default_result.status == Status.OK
    for j in THREE_ACTUATOR_JOINTS:
        for mine, si, unit in ((r.wrenches.force_N, default_result.wrenches.force_N, force),
                               (r.wrenches.torque_Nm, default_result.wrenches.torque_Nm, torque)):  # fmt: skip
            scale = np.abs(si[j][ok]).max() + 1.0
            assert np.abs(mine[j][ok] / unit - si[j][ok]).max() <= 1e-9 * scale, j
    np.testing.assert_allclose(r.efforts[ok] / torque, default_result.efforts[ok], rtol=1e-9, atol=1e-9)


def _assert_never_ok_on_non_finite(r):
    ok = r.status == Status.OK
    assert (
        np.all(np.isfinite(stacked(r)[ok])) and np.all(np.isfinite(r.efforts[ok])) and np.all(np.isfinite(r.cond[ok]))
    )
    bad = ~ok
    assert np.all(np.isnan(stacked(r)[bad])) and np.all(np.isnan(r.efforts[bad]))


def test_infinite_threshold_never_reports_nan_as_ok(limb, demo_motion, demo_trial):
    """Issue H: theta1, theta6, theta9 with singular_cond = inf gave 420 'ok' rows of NaN."""
    r = three_actuator(
        limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, ("theta1", "theta6", "theta9"), singular_cond=np.inf
    )
    _assert_never_ok_on_non_finite(r)
    exact = np.isinf(r.cond)
    # the exactly singular frames of this set: how many meet an exactly zero pivot depends on the LU's rounding
    # (46 with the kernel's Eigen, 395 with NumPy's LAPACK, 420 with SciPy's); the others are singular to
    # working precision, asserted below
    assert exact.sum() >= 20
    assert np.all(r.status[exact] == Status.SINGULAR) and np.all(r.singular[exact])
    # The other frames are singular to working precision (cond >= 1/eps): flagged too, not finite garbage.
    assert np.all(r.cond[~exact] >= WORKING_PRECISION_COND) and np.all(r.singular)
    # An ordinary actuator set with singular_cond = inf: every frame solved, the demo's peak included.
    r = three_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, singular_cond=np.inf)
    _assert_never_ok_on_non_finite(r)
    assert np.all(r.status == Status.OK) and not r.singular.any()


@pytest.mark.parametrize("singular_cond", [DEFAULT_SINGULAR_COND, np.inf])
def test_overflowing_load_is_non_finite_whatever_the_threshold(limb, demo_motion, demo_trial, singular_cond):
    rows = [0, 1, 2]
    Fd = demo_trial.Fd_N[rows].copy()
    Fd[1] = 1e308  # F_d × moment arm overflows to inf, inf - inf = nan
    motion = ph.sub_motion(demo_motion, rows)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the overflow itself
        r = three_actuator(limb, motion, Fd, demo_trial.Td7_Nm[rows], singular_cond=singular_cond)
    assert list(r.status) == [Status.OK, Status.NON_FINITE, Status.OK]
    assert not r.singular.any() and np.isfinite(r.cond[1])
    _assert_never_ok_on_non_finite(r)


def test_cli_infinite_threshold_never_writes_ok_nan_rows(tmp_path):
    lines = demo_trial_path().read_text().splitlines()
    trial = tmp_path / "trial.csv"
    trial.write_text("\n".join(lines[:21]) + "\n")  # 20 frames
    out = tmp_path / "out"
    argv = ["analyze", str(trial), "--out", str(out), "--quiet", "--actuators", "theta1,theta6,theta9"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        code = cli.main([*argv, "--singular-cond", "inf"])
    assert code == 1  # frames without a valid result
    with (out / "forces_three_actuator.csv").open() as f:
        body = list(csv.DictReader(f))
    assert len(body) == 20
    assert {r["status"] for r in body} == {"singular"} and {r["singular"] for r in body} == {"true"}
    assert all(r[c] == "nan" for r in body for c in COLUMNS)
    assert all(float(r["cond"]) >= WORKING_PRECISION_COND for r in body)


# --- no analysis changes the caller's model -----------------------------------------------------


def _model_state(limb):
    """r1z and every closure placement of a model, as plain arrays."""
    placements = [
        p.homogeneous.copy() for c in limb.closures for p in (c.model.joint1_placement, c.model.joint2_placement)
    ]
    return limb.r1z_m, placements


def _assert_same_state(limb, state):
    r1z, placements = _model_state(limb)
    assert r1z == state[0]
    for mine, before in zip(placements, state[1], strict=True):
        np.testing.assert_array_equal(mine, before)


def test_at_r1z_returns_an_independent_copy(limb, demo_motion):
    fresh = load()
    before = _model_state(fresh)
    moved = fresh.at_r1z(0.01)
    _assert_same_state(fresh, before)
    assert moved.r1z_m == 0.01 and moved.model is fresh.model
    assert moved.data is not fresh.data
    assert all(
        a.model is not b.model and a.data is not b.data for a, b in zip(moved.closures, fresh.closures, strict=True)
    )
    q = demo_motion.q[100]  # closed at r1z = 0: loop 1 is now open by 1 cm along Z0, loop 2 still closed
    r0, r1 = closure_residual(fresh, q), closure_residual(moved, q)
    assert np.abs(r0).max() < 1e-9
    np.testing.assert_allclose(np.abs(r1[:3]), [0.0, 0.0, 0.01], atol=1e-9)
    np.testing.assert_allclose(r1[3:], r0[3:], atol=1e-12)


def test_three_actuator_does_not_change_the_callers_model(demo_motion, demo_trial):
    fresh = load()
    before = _model_state(fresh)
    rows = [0, 400]
    moved = solve_displacement(load().at_r1z(0.003), demo_trial.inputs[rows])  # a motion at another r1z
    assert moved.ok.all()
    three_actuator(fresh, moved, demo_trial.Fd_N[rows], demo_trial.Td7_Nm[rows])
    _assert_same_state(fresh, before)


def test_analyze_does_not_change_a_given_model():
    demo = read_trial(demo_trial_path())
    n, r1z_m = 15, 0.002
    r1 = demo.r1_m[:n].copy()
    r1[:, 2] = r1z_m
    trial = Trial(None, demo.t_s[:n], r1, demo.theta11_rad[:n], demo.Fd_N[:n], demo.Td7_Nm[:n])
    fresh = load()
    before = _model_state(fresh)
    out = analyze(trial, limb=fresh)
    _assert_same_state(fresh, before)
    assert out.motion.r1z_m == r1z_m and out.motion.ok.all()  # the analysis ran at the trial's r1z
    assert np.all(out.three[1.0].status == Status.OK)


# --- dynamics hook (issue E): rnea with v and a --------------------------------------------------


def test_zero_rates_give_the_static_results_exactly(limb, demo_motion, demo_trial, default_result):
    zeros = np.zeros((N_DEMO, limb.model.nv))
    explicit = three_actuator(
        limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, velocities=None, accelerations=None
    )
    moving = three_actuator(
        limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, velocities=zeros, accelerations=zeros
    )
    for r in (explicit, moving):
        np.testing.assert_array_equal(stacked(r), stacked(default_result))
        np.testing.assert_array_equal(r.efforts, default_result.efforts)
        np.testing.assert_array_equal(r.cond, default_result.cond)
        np.testing.assert_array_equal(r.cond_si, default_result.cond_si)
        np.testing.assert_array_equal(r.status, default_result.status)


@pytest.mark.parametrize("kwargs", [{"velocities": np.zeros((3, 14))}, {"accelerations": np.zeros((2, 15))}])
def test_bad_rates_shape_raises(limb, demo_motion, demo_trial, kwargs):
    rows = [0, 1, 2]
    with pytest.raises(InvalidParameterError, match="nv"):
        three_actuator(limb, ph.sub_motion(demo_motion, rows), demo_trial.Fd_N[rows], demo_trial.Td7_Nm[rows], **kwargs)


def test_inertia_sits_on_the_three_bones(limb):
    model = limb.model
    bones = {model.getJointId(j) for j, _ in ph.BONES.values()}
    masses = {jid: model.inertias[jid].mass for jid in range(model.njoints)}
    assert sum(m for jid, m in masses.items() if jid not in bones) == 0.0
    p = limb.params
    assert [masses[model.getJointId(j)] for j, _ in ph.BONES.values()] == pytest.approx([p.m2_kg, p.m3_kg, p.m4_kg])


@settings(deadline=None, max_examples=15)
@given(k=frames, d=offsets, load=loads, seed=st.integers(0, 2**32 - 1))
def test_newton_euler_random_closed_configurations(limb, demo_motion, k, d, load, seed):
    """With v and a, each bone's wrenches sum to its rate of momentum (conventions, "Rates"), to 1e-9."""
    q = ph.perturbed_configuration(limb, demo_motion.q[k], d)
    assume(q is not None)
    Fd, Td7 = load
    rng = np.random.default_rng(seed)
    # A velocity the closed loops allow (in the closure Jacobian's null space); any acceleration.
    v = null_space(closure_jacobian(limb, q)) @ rng.normal(0.0, 2.0, 3)
    a = rng.normal(0.0, 10.0, limb.model.nv)
    solver = ThreeActuatorSolver(limb)
    out = np.zeros((5, 6))
    eff, lam, cond, _ = solver.solve(q, Fd, Td7, out, v, a)
    assume(cond < DEFAULT_SINGULAR_COND)
    w = ph.wrenches_from_frame(out)
    mag = np.abs(out).max()
    expected = ph.inertial_wrenches(limb, q, v, a)
    assert max(np.abs(x).max() for x in expected.values()) > 0.1  # the inertial terms are not negligible
    residuals = ph.equilibrium_residuals(limb, q, w, Fd, Td7)  # sum of wrenches on each bone, gravity included
    for key, res in residuals.items():
        assert np.abs(res - expected[key]).max() <= ph.tolerance(mag), (key, res, expected[key])
    # The free coordinates stay frictionless, and differ from the static solution.
    check_frictionless(limb, q, w, DEFAULT_ACTUATORS, eff)
    static = np.zeros((5, 6))
    solver.solve(q, Fd, Td7, static)
    assert np.abs(static - out).max() > 1e-3


@pytest.mark.parametrize("moving", [False, True])
def test_batched_trial_equals_rnea_frame_by_frame(limb, demo_motion, demo_trial, moving):
    """three_actuator solves the whole trial at once (joint wrenches linear in λ); each frame equals Pinocchio's
    rnea run with that frame's solved loop wrenches, and the one-frame ThreeActuatorSolver.solve."""
    rng = np.random.default_rng(11)
    n, nv = len(demo_motion), limb.model.nv
    v, a = (rng.normal(size=(n, nv)), rng.normal(size=(n, nv))) if moving else (None, None)
    r = three_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, velocities=v, accelerations=a)
    solver, out, one = ThreeActuatorSolver(limb), np.zeros((5, 6)), np.zeros((5, 6))
    batched = stacked(r)
    checked = 0
    for k in range(0, n, 23):
        if r.status[k] != Status.OK:
            continue
        q, Fd, Td = demo_motion.q[k], demo_trial.Fd_N[k], demo_trial.Td7_Nm[k]
        vk, ak = (None, None) if v is None else (v[k], a[k])
        eff, lam, cond, cond_si = solver.solve(q, Fd, Td, one, vk, ak)
        rnea = ph.LoopWrenchRnea(limb)
        rnea.update(q, Fd, Td, vk, ak)
        tau = rnea.joint_wrenches(q, lam, out)  # rnea with the loop wrenches as external forces
        scale = 1.0 + np.abs(out).max()
        assert np.abs(batched[k].reshape(5, 6) - out).max() <= 1e-11 * scale, k
        assert np.abs(one - out).max() <= 1e-11 * scale, k
        np.testing.assert_allclose(r.efforts[k], tau[solver.act_idx], rtol=0, atol=1e-11 * scale)
        np.testing.assert_allclose(eff, r.efforts[k], rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose([cond, cond_si], [r.cond[k], r.cond_si[k]], rtol=1e-12)
        checked += 1
    assert checked >= 30


def test_chunked_trial_equals_one_batch(limb, demo_motion, demo_trial, monkeypatch):
    """The batched analyses run in chunks of FRAMES_PER_CHUNK frames (bounded memory); chunk edges change
    nothing, and progress reports the frames done over the whole trial after each chunk, in order."""
    import limbmodel.physics.statics as statics_module
    from limbmodel.physics.sharing import multi_actuator

    def run():
        calls = {"three": [], "multi": []}
        args = (limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm)
        three = three_actuator(*args, progress=lambda k, n: calls["three"].append((k, n)))
        multi = multi_actuator(*args, progress=lambda k, n: calls["multi"].append((k, n)))
        bounded = multi_actuator(*args, bounds={"T32x_Nm": (-0.5, 0.5)})  # warm starts run across chunk edges
        return three, (multi, bounded), calls

    three_one, multi_one, _ = run()
    monkeypatch.setattr(statics_module, "FRAMES_PER_CHUNK", 37)
    three, multi, calls = run()
    n = len(demo_motion)
    assert calls["three"] == calls["multi"] == [(min(k + 37, n), n) for k in range(0, n, 37)]
    np.testing.assert_array_equal(stacked(three), stacked(three_one))
    np.testing.assert_array_equal(three.efforts, three_one.efforts)
    np.testing.assert_array_equal(three.cond, three_one.cond)
    np.testing.assert_array_equal(three.status, three_one.status)
    for chunked, one in zip(multi, multi_one, strict=True):
        for j in chunked.wrenches.force_N:
            np.testing.assert_array_equal(chunked.wrenches.force_N[j], one.wrenches.force_N[j])
            np.testing.assert_array_equal(chunked.wrenches.torque_Nm[j], one.wrenches.torque_Nm[j])
        np.testing.assert_array_equal(chunked.status, one.status)
        np.testing.assert_array_equal(chunked.iterations, one.iterations)
    assert (multi[1].iterations > 0).any()  # the bound is active: ProxSuite ran
