"""Multi-actuator load-sharing QP (conventions; eqs. 24-26): golden values, KKT, equilibrium, robustness, dynamics.

The QP is built from Pinocchio (x = x0 + N y); every check here takes the equilibrium
independently, from ``independent.py`` at Pinocchio's configuration (``physics.py``): the 18
equations as A x = b. Optimality is checked without the solver's multipliers (feasibility and
a vanishing reduced gradient Zᵀ H x, Z a null-space basis of A), against the exact KKT solution
and, with bounds, against SciPy.
"""

from __future__ import annotations

import dataclasses
import time

import independent as ind
import numpy as np
import physics as ph
import pinocchio as pin
import pytest
import scipy.linalg
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

from limbmodel.errors import InvalidParameterError
from limbmodel.model.limb import load as load_limb
from limbmodel.model.params import PAPER
from limbmodel.names import MULTI_ACTUATOR_JOINTS
from limbmodel.physics import sharing
from limbmodel.physics.closure import ClosureEvaluator
from limbmodel.physics.sharing import (
    VARIABLES,
    LoadSharingSolver,
    SharingProblemBuilder,
    SharingWeights,
    multi_actuator,
)
from limbmodel.physics.statics import Statics, three_actuator
from limbmodel.status import Status

N_DEMO = 889
TOL = ph.TOL
COLUMNS = ind.wrench_columns(MULTI_ACTUATOR_JOINTS)

frames = st.integers(0, N_DEMO - 1)
vectors24 = st.lists(st.floats(-100.0, 100.0), min_size=24, max_size=24).map(np.array)
vectors6 = st.lists(st.floats(-100.0, 100.0), min_size=6, max_size=6).map(np.array)
loads = st.lists(st.floats(-20.0, 20.0), min_size=6, max_size=6).map(lambda v: (np.array(v[:3]), np.array(v[3:]) / 10))
positive = st.floats(1e-3, 1e3)


def x_matrix(result) -> np.ndarray:
    """(N, 24) QP vectors of a result, in VARIABLES order."""
    w = result.wrenches
    return np.column_stack([np.concatenate([w.force_N[j], w.torque_Nm[j]], axis=1) for j in MULTI_ACTUATOR_JOINTS])


def spec_objective(x: np.ndarray, w: SharingWeights) -> float:
    """J of docs/conventions.md: s1² w1 |F43|² + w2 |T12|² + w3 |T32|² + w4 |T43|² + w5 |T42|²."""
    b = {j: (x[6 * i : 6 * i + 3], x[6 * i + 3 : 6 * i + 6]) for i, j in enumerate(MULTI_ACTUATOR_JOINTS)}
    return float(
        w.s1**2 * w.w1 * b["43"][0] @ b["43"][0]
        + w.w2 * b["12"][1] @ b["12"][1]
        + w.w3 * b["32"][1] @ b["32"][1]
        + w.w4 * b["43"][1] @ b["43"][1]
        + w.w5 * b["42"][1] @ b["42"][1]
    )


def spec_equalities(limb, q, Fd, Td7) -> tuple[np.ndarray, np.ndarray]:
    """(A (18, 24), b) with A x = b exactly eqs. (3)-(6), (25)-(26), from ``independent.py``."""
    M, b = ph.equilibrium_system(limb, q, Fd, Td7)
    return M[:, :24], b  # F13 = T13 = 0


def kkt_solution(H, A, b, extra=None):
    """Exact solution of the equality-constrained QP's KKT system; ``extra`` = (rows, values) appended to A x = b."""
    if extra is not None:
        A = np.vstack([A, extra[0]])
        b = np.concatenate([b, extra[1]])
    m = A.shape[0]
    kkt = np.block([[H, A.T], [A, np.zeros((m, m))]])
    sol = np.linalg.solve(kkt, np.concatenate([np.zeros(24), b]))
    return sol[:24], sol[24:]


def newton_euler_residuals(limb, q, v, a, w, Fd, Td7) -> dict[str, np.ndarray]:
    """Static residuals of ``physics.py`` minus each bone's inertial wrench (``physics.inertial_wrenches``)."""
    res = ph.equilibrium_residuals(limb, q, w, Fd, Td7)
    inertial = ph.inertial_wrenches(limb, q, v, a)
    return {key: r - inertial[key] for key, r in res.items()}


@pytest.fixture(scope="module")
def multi_default(limb, demo_motion, demo_trial):
    return multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm)


@pytest.fixture(scope="module")
def x_default(multi_default):
    return x_matrix(multi_default)


# --- golden values ---------------------------------------------------------------------------


def test_variables_are_the_spec_columns():
    assert tuple(COLUMNS) == VARIABLES


def test_golden_multi_actuator(multi_default, x_default, reference):
    ref = reference["forces_multi_actuator"]
    assert len(ref) == N_DEMO == len(multi_default.t_s)
    assert np.all(multi_default.status == "ok"), np.unique(multi_default.status)
    assert np.max(multi_default.primal_residual) <= TOL
    for i, c in enumerate(COLUMNS):
        err = np.abs(x_default[:, i] - ref[c])
        assert err.max() <= 1e-6, f"{c}: max error {err.max():.3e} at t={ref['t_s'][err.argmax()]}"


def test_objective_is_spec_objective(multi_default, x_default):
    w = SharingWeights()
    expected = np.array([spec_objective(x, w) for x in x_default])
    np.testing.assert_allclose(multi_default.objective, expected, rtol=1e-12, atol=1e-15)


# --- the QP is the paper's problem -------------------------------------------------------------


@settings(deadline=None, max_examples=20)
@given(x=vectors24, s1=positive, ws=st.lists(positive, min_size=5, max_size=5))
def test_hessian_is_spec_objective(limb, x, s1, ws):
    w = SharingWeights(s1, *ws)
    H = SharingProblemBuilder(limb, w).H
    assert 0.5 * x @ H @ x == pytest.approx(spec_objective(x, w), rel=1e-12, abs=1e-9)


@settings(deadline=None, max_examples=20)
@given(k=frames, y=vectors6, load=loads)
def test_feasible_set_is_spec_equilibrium(limb, demo_motion, k, y, load):
    """Every x0 + N y meets eqs. (3)-(6), (25)-(26), and N spans all their solutions (A N = 0, rank 6)."""
    Fd, Td7 = load
    q = demo_motion.q[k]
    p = SharingProblemBuilder(limb).build(q, Fd, Td7)
    A, b = spec_equalities(limb, q, Fd, Td7)
    x = p.x(y[None])[0]
    tol = ph.tolerance(np.abs(x).max(), demo_motion.closure_residual[k])
    assert np.abs(A @ x - b).max() <= tol
    assert np.abs(A @ p.N[0]).max() <= ph.tolerance(1.0, demo_motion.closure_residual[k])
    assert np.linalg.matrix_rank(p.N[0]) == 6 and np.linalg.matrix_rank(A) == 18


def test_loop_wrench_map_is_the_linear_part_of_joint_wrenches(limb, demo_motion, demo_trial):
    """Statics.loop_wrench_map: rnea with loop wrenches lam = open_tree_wrenches + map @ lam0, for both loops."""
    rng = np.random.default_rng(3)
    statics, rnea = Statics(limb), ph.LoopWrenchRnea(limb)
    for k in (0, 300, 700):
        q, Fd, Td7 = demo_motion.q[k], demo_trial.Fd_N[k], demo_trial.Td7_Nm[k]
        base = np.zeros((5, 6))
        statics.open_tree_wrenches(q, Fd, Td7, base)
        for c, closure in enumerate(limb.closures):
            m = statics.loop_wrench_map(c, np.zeros((5, 6, 6)))
            cm = closure.model
            pin.forwardKinematics(limb.model, limb.data, q)
            R = (limb.data.oMi[cm.joint1_id] * cm.joint1_placement).rotation
            lam0 = rng.normal(size=6) * 10
            lam = np.zeros(12)
            lam[6 * c : 6 * c + 3], lam[6 * c + 3 : 6 * c + 6] = R.T @ lam0[:3], R.T @ lam0[3:]
            rnea.update(q, Fd, Td7)
            out = np.zeros((5, 6))
            rnea.joint_wrenches(q, lam, out)
            assert np.abs(out - base - m @ lam0).max() <= 1e-12, (k, c)


# --- optimality, checked independently of ProxSuite's multipliers ------------------------------


@pytest.mark.parametrize("k", range(0, N_DEMO, 37))
def test_kkt_conditions(limb, demo_motion, demo_trial, x_default, k):
    H = SharingWeights().hessian()
    A, b = spec_equalities(limb, demo_motion.q[k], demo_trial.Fd_N[k], demo_trial.Td7_Nm[k])
    x = x_default[k]
    assert np.abs(A @ x - b).max() <= TOL
    Z = scipy.linalg.null_space(A)
    assert Z.shape == (24, 6)  # 24 variables, 18 independent equilibrium equations
    assert np.linalg.eigvalsh(Z.T @ H @ Z).min() > 0  # strictly convex on the feasible set
    assert np.abs(Z.T @ H @ x).max() <= TOL  # reduced gradient
    x_kkt, _ = kkt_solution(H, A, b)
    assert np.abs(x - x_kkt).max() <= 1e-8
    lsq = np.linalg.lstsq(np.block([[H, A.T], [A, np.zeros((18, 18))]]), np.r_[np.zeros(24), b], rcond=None)[0]
    assert np.abs(x - lsq[:24]).max() <= 1e-8


# --- equilibrium and Pinocchio -----------------------------------------------------------------


def test_equilibrium_body_by_body(limb, demo_motion, demo_trial, x_default):
    worst = {}
    for k in range(N_DEMO):
        w = ph.wrenches_from_vector(x_default[k])
        res = ph.equilibrium_residuals(limb, demo_motion.q[k], w, demo_trial.Fd_N[k], demo_trial.Td7_Nm[k])
        for body, r in res.items():
            worst[body] = max(worst.get(body, 0.0), float(np.abs(r).max()))
    assert max(worst.values()) <= TOL, worst


def test_total_ground_force_is_fixed_by_gravity_and_load(limb, multi_default, demo_trial):
    """Summing the three bodies: F12 = -F_d - (m2 + m3 + m4) g, whatever the weights."""
    p = limb.params
    expected = -demo_trial.Fd_N - (p.m2_kg + p.m3_kg + p.m4_kg) * p.gravity
    np.testing.assert_allclose(multi_default.wrenches.force_N["12"], expected, atol=TOL)


@pytest.mark.parametrize("k", range(0, N_DEMO, 49))
def test_pinocchio_statics_reproduces_qp_wrenches(limb, demo_motion, demo_trial, x_default, k):
    """Feed the QP's F43, T43 back as loop-2 wrench into rnea as external forces (loop 1 carries nothing).

    The loop-2 cut is c1 = loop2_radius (on the radius, at J_Dr, parallel to frame 7) and
    c2 = loop2_ulna (the Cr chain's tip). The loop wrench acts +lambda at c2 and -lambda at c1, both
    expressed in c1 about its origin. The Cr chain receives from the radius the wrench
    -(F43, T43) (T43 is about J_Dr = c1's origin), so lambda_2 = -(R_0_7^T F43, R_0_7^T T43), lambda_1 = 0.
    """
    q, Fd, Td7 = demo_motion.q[k], demo_trial.Fd_N[k], demo_trial.Td7_Nm[k]
    w = ph.wrenches_from_vector(x_default[k])
    R07 = ph.pose(limb, q).R07
    F43, T43 = w["43"]
    lam = np.zeros(12)
    lam[6:9], lam[9:12] = -R07.T @ F43, -R07.T @ T43
    rnea = ph.LoopWrenchRnea(limb)
    rnea.update(q, Fd, Td7)
    out = np.zeros((5, 6))
    tau = rnea.joint_wrenches(q, lam, out)
    mag = np.abs(x_default[k]).max()
    tol = ph.tolerance(mag, demo_motion.closure_residual[k]) + 1e-9  # + the QP's own residual (<= 1e-10)
    pin_w = ph.wrenches_from_frame(out)
    for j in MULTI_ACTUATOR_JOINTS:
        np.testing.assert_allclose(np.concatenate(pin_w[j]), np.concatenate(w[j]), atol=tol, err_msg=j)
    assert np.abs(out[4]).max() <= 1e-12  # F13 = T13 = 0: the robot acts through F_d, T_d alone
    # Every coordinate is actuated: rnea's efforts are the QP wrenches' generalized forces.
    gf = ph.generalized_forces(limb, q, w)
    for name, value in gf.items():
        assert tau[limb.index(name)] == pytest.approx(value, abs=tol), name


# --- the paper's findings ----------------------------------------------------------------------


def test_T32_is_not_zero(multi_default):
    assert np.abs(multi_default.wrenches.torque_Nm["32"]).max() > 1e-3


def test_solution_affine_in_load_scale(limb, demo_motion, demo_trial, x_default):
    """Gravity is not scaled, so the solution is affine (not proportional) in k: x(1.5) = (x(1) + x(2)) / 2."""
    x = {1.0: x_default}
    for k in (1.5, 2.0):
        r = multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, load_scale=k)
        assert np.all(r.status == "ok")
        x[k] = x_matrix(r)
        p = limb.params
        f12 = -k * demo_trial.Fd_N - (p.m2_kg + p.m3_kg + p.m4_kg) * p.gravity
        np.testing.assert_allclose(r.wrenches.force_N["12"], f12, atol=TOL)
    assert np.abs(x[1.5] - 0.5 * (x[1.0] + x[2.0])).max() <= 1e-8
    assert np.abs(x[2.0] - 2 * x[1.0]).max() > 1.0  # not proportional


# --- weights and bounds ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs", [{"s1": -1.0}, {"s1": 0.0}, {"w3": 0.0}, {"w1": -2.0}, {"w5": float("nan")}, {"w2": float("inf")}]
)
def test_bad_weights_raise(kwargs):
    with pytest.raises(InvalidParameterError):
        SharingWeights(**kwargs)


def test_bad_load_scale_raises(limb, demo_motion, demo_trial):
    with pytest.raises(InvalidParameterError):
        multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, load_scale=-0.5)


def test_large_w3_drives_T32_to_zero(limb, demo_motion, demo_trial, multi_default):
    base = np.abs(multi_default.wrenches.torque_Nm["32"]).max()
    maxima = []
    for w3 in (1e2, 1e4, 1e6):
        r = multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, weights=SharingWeights(w3=w3))
        assert np.all(r.status == "ok")
        assert np.max(r.primal_residual) <= TOL
        maxima.append(np.abs(r.wrenches.torque_Nm["32"]).max())
    assert base > maxima[0] > maxima[1] > maxima[2]
    assert maxima[2] <= 1e-4 * base


def test_T32x_bound_respected_with_kkt(limb, demo_motion, demo_trial, multi_default, x_default):
    bound = 1e-3
    i = VARIABLES.index("T32x_Nm")
    r = multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, bounds={"T32x_Nm": (-bound, bound)})
    assert np.all(r.status == "ok")
    assert np.max(r.primal_residual) <= TOL
    x = x_matrix(r)
    assert np.abs(x[:, i]).max() <= bound + 1e-8
    active = np.abs(x_default[:, i]) > bound
    assert active.sum() > 100  # the bound really binds
    assert np.all(r.objective >= multi_default.objective - 1e-9)  # a constrained minimum is not lower
    H = SharingWeights().hessian()
    e = np.zeros((1, 24))
    e[0, i] = 1.0
    for k in range(0, N_DEMO, 29):
        A, b = spec_equalities(limb, demo_motion.q[k], demo_trial.Fd_N[k], demo_trial.Td7_Nm[k])
        assert np.abs(A @ x[k] - b).max() <= TOL
        if active[k]:
            # Active set {x_i = ±bound}: stationarity H x + A^T y + nu e_i = 0, nu of the bound's sign.
            side = np.sign(x_default[k, i])
            x_kkt, mult = kkt_solution(H, A, b, (e, np.array([side * bound])))
            assert side * mult[-1] >= -1e-9, (k, mult[-1])
        else:
            x_kkt, _ = kkt_solution(H, A, b)
        assert np.abs(x[k] - x_kkt).max() <= 1e-6, k


def test_infeasible_bounds_flag_frames_without_raising(limb, demo_motion, demo_trial, reference):
    """F12z is fixed by gravity and the load (F12 = -F_d - sum m g), so bounding it to (100, 101) N is infeasible.

    Three demo frames, all infeasible; a fourth frame the displacement analysis did not solve
    keeps its own status. ProxSuite's work on an infeasible frame is bounded (well under 1 s).
    """
    F12z = reference["forces_multi_actuator"]["F12z_N"][0]
    assert abs(F12z - 21.582) < 1e-3  # far outside the bound
    motion = ph.sub_motion(demo_motion, [0, 1, 2, 3])
    motion.q[3] = np.nan
    motion.status = np.array(["ok", "ok", "ok", "unreachable"])
    t0 = time.perf_counter()
    r = multi_actuator(limb, motion, demo_trial.Fd_N[:4], demo_trial.Td7_Nm[:4], bounds={"F12z_N": (100.0, 101.0)})
    assert time.perf_counter() - t0 < 3.0
    assert list(r.status) == ["infeasible", "infeasible", "infeasible", "unreachable"]
    assert np.all(r.primal_residual[:3] > 1.0)  # F12z misses its bound by ~78 N
    assert np.all(np.isnan(x_matrix(r))) and np.all(np.isnan(r.objective))


def test_unknown_bound_name_lists_valid_names(limb, demo_motion, demo_trial):
    with pytest.raises(InvalidParameterError) as e:
        multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, bounds={"T32w_Nm": (-1.0, 1.0)})
    assert "T32w_Nm" in str(e.value)
    assert all(v in str(e.value) for v in VARIABLES)


def test_reversed_bound_raises(limb, demo_motion, demo_trial):
    with pytest.raises(InvalidParameterError):
        multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, bounds={"T32x_Nm": (1.0, -1.0)})


# --- other parameters: one source for masses ----------------------------------------------------


def test_vertical_support_agrees_for_other_parameters(demo_motion, demo_trial):
    """A 62 kg operator: both analyses carry the model's own weight (they gave 21.58 vs 23.74 N before).

    Whole-limb equilibrium: the external vertical forces F12z + F13z equal the weight minus F_d z,
    the weight read from the model's inertias.
    """
    limb62 = load_limb(dataclasses.replace(PAPER, operator_mass_kg=62.0))
    model = limb62.model
    weight = -model.gravity.linear[2] * sum(model.inertias[j].mass for j in range(model.njoints))
    assert weight == pytest.approx(62.0 * (0.028 + 0.016) * 9.81, rel=1e-12)
    rows = list(range(0, N_DEMO, 10))
    motion = ph.sub_motion(demo_motion, rows)  # the geometry is the paper's: the motion still closes
    Fd, Td7 = demo_trial.Fd_N[rows], demo_trial.Td7_Nm[rows]
    multi = multi_actuator(limb62, motion, Fd, Td7)
    three = three_actuator(limb62, motion, Fd, Td7)
    expected = weight - Fd[:, 2]
    assert np.all(multi.status == "ok")
    np.testing.assert_allclose(multi.wrenches.force_N["12"][:, 2], expected, rtol=0, atol=TOL)
    ok = three.status == "ok"
    assert ok.sum() > 0.9 * len(rows)
    support = three.wrenches.force_N["12"][:, 2] + three.wrenches.force_N["13"][:, 2]
    mag = np.abs(three.wrenches.force_N["13"]).max(axis=1)
    assert np.all(np.abs(support - expected)[ok] <= ph.tolerance(1.0) + 1e-12 * mag[ok])
    assert abs(multi.wrenches.force_N["12"][0, 2] - 21.582) > 3.0  # not the 75 kg operator's support


# --- bounds: KKT and an independent solver --------------------------------------------------------


def test_bounded_solution_meets_kkt_and_matches_scipy(limb, demo_motion, demo_trial, x_default):
    """Two active bounds; KKT from the solver's multipliers on the independent equalities; SciPy's SLSQP agrees."""
    rows = [0, 250, 500, 750]
    i42 = VARIABLES.index("T42z_Nm")
    b42 = 0.5 * np.abs(x_default[rows, i42]).min()
    bounds = {"T32x_Nm": (-1e-3, 1e-3), "T42z_Nm": (-b42, b42)}
    builder = SharingProblemBuilder(limb, bounds=bounds)
    q, Fd, Td7 = demo_motion.q[rows], demo_trial.Fd_N[rows], demo_trial.Td7_Nm[rows]
    sol = LoadSharingSolver().solve(builder.build_frames(q, Fd, Td7))
    assert np.all(sol.status == Status.OK)
    H = SharingWeights().hessian()
    lower, upper = builder.lower, builder.upper
    for n, k in enumerate(rows):
        x, nu = sol.x[n], sol.bound_multipliers[n]
        A, b = spec_equalities(limb, q[n], Fd[n], Td7[n])
        assert np.abs(A @ x - b).max() <= TOL
        assert np.all(x >= lower - 1e-12) and np.all(x <= upper + 1e-12)
        at_upper, at_lower = np.isclose(x, upper, rtol=0, atol=1e-12), np.isclose(x, lower, rtol=0, atol=1e-12)
        assert at_upper[i42] or at_lower[i42]  # the T42z bound binds
        assert np.all(nu[at_upper] >= 0) and np.all(nu[at_lower] <= 0) and np.all(nu[~(at_upper | at_lower)] == 0)
        Z = scipy.linalg.null_space(A)
        assert np.abs(Z.T @ (H @ x + nu)).max() <= 1e-9  # stationarity on the feasible set
        ref = scipy.optimize.minimize(
            lambda v: 0.5 * v @ H @ v,
            x_default[k],
            jac=lambda v: H @ v,
            method="SLSQP",
            constraints=[{"type": "eq", "fun": lambda v, A=A, b=b: A @ v - b, "jac": lambda v, A=A: A}],
            bounds=list(zip(lower, upper, strict=True)),
            options={"ftol": 1e-12, "maxiter": 1000},
        )
        assert ref.success, ref.message
        assert 0.5 * x @ H @ x <= ref.fun * (1 + 1e-9) + 1e-15
        np.testing.assert_allclose(x, ref.x, rtol=0, atol=1e-5)  # SLSQP itself is good to ~1e-6 here


# --- robustness ------------------------------------------------------------------------------------

BOUNDS = {"T32x_Nm": (-1e-3, 1e-3)}


def test_frame_after_a_skipped_or_failed_frame_starts_cold(limb, demo_motion, demo_trial):
    """Frame 12 after a skipped frame, or after an infeasible one, is solved exactly as on its own."""
    rows = [10, 11, 12]
    Fd, Td7 = demo_trial.Fd_N[rows].copy(), demo_trial.Td7_Nm[rows]
    alone = multi_actuator(limb, ph.sub_motion(demo_motion, [12]), Fd[2:], Td7[2:], bounds=BOUNDS)
    warm = multi_actuator(limb, ph.sub_motion(demo_motion, rows), Fd, Td7, bounds=BOUNDS)
    assert np.all(warm.status == "ok")
    assert warm.iterations[2] != alone.iterations[0]  # warm-started after an ok frame: another path
    skipped = ph.sub_motion(demo_motion, rows)
    skipped.q[1], skipped.status = np.nan, np.array(["ok", "no_convergence", "ok"])
    r = multi_actuator(limb, skipped, Fd, Td7, bounds=BOUNDS)
    assert list(r.status) == ["ok", "no_convergence", "ok"]
    assert np.array_equal(x_matrix(r)[2], x_matrix(alone)[0]) and r.iterations[2] == alone.iterations[0]
    # Frame 11's robot pushes up 500 N: F12z = weight - F_d z < 0 breaks the F12z bound, frame 11 alone.
    bounds = {**BOUNDS, "F12z_N": (0.0, 100.0)}
    Fd[1, 2] = 500.0
    alone = multi_actuator(limb, ph.sub_motion(demo_motion, [12]), Fd[2:], Td7[2:], bounds=bounds)
    r = multi_actuator(limb, ph.sub_motion(demo_motion, rows), Fd, Td7, bounds=bounds)
    assert list(r.status) == ["ok", "infeasible", "ok"]
    assert np.array_equal(x_matrix(r)[2], x_matrix(alone)[0]) and r.iterations[2] == alone.iterations[0]


def test_huge_load_scale_is_ok_and_affine(limb, demo_motion, demo_trial, x_default):
    """k = 1e5: every frame ok (relative tolerance), x(k) = x(0) + k (x(1) - x(0)), equilibrium relative."""
    k = 1e5
    r = multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, load_scale=k)
    assert np.all(r.status == "ok")
    x0 = x_matrix(multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, load_scale=0.0))
    xk = x_matrix(r)
    assert np.abs(xk - (x0 + k * (x_default - x0))).max() <= 1e-12 * np.abs(xk).max()
    rows = list(range(0, N_DEMO, 40))
    rb = multi_actuator(
        limb, ph.sub_motion(demo_motion, rows), demo_trial.Fd_N[rows], demo_trial.Td7_Nm[rows], load_scale=k,
        bounds=BOUNDS,
    )  # fmt: skip
    assert np.all(rb.status == "ok")
    xb = x_matrix(rb)
    assert np.abs(xb[:, VARIABLES.index("T32x_Nm")]).max() <= 1e-3 + 1e-15 * np.abs(xb).max()  # round-off of x0 + N y
    for n, f in enumerate(rows):
        A, b = spec_equalities(limb, demo_motion.q[f], k * demo_trial.Fd_N[f], k * demo_trial.Td7_Nm[f])
        assert np.abs(A @ xb[n] - b).max() <= ph.tolerance(np.abs(xb[n]).max(), demo_motion.closure_residual[f])


def test_iteration_cap_caps_work_and_is_not_infeasibility(limb, demo_motion, demo_trial, monkeypatch):
    """max_iter x max_iter_in bounds ProxSuite's steps; the active-set method then ends at the same exact optimum.

    A frame whose KKT conditions the solvers do not reach is max_iterations, never infeasible.
    """
    rows = list(range(0, N_DEMO, 100))
    problem = SharingProblemBuilder(limb, bounds=BOUNDS).build_frames(
        demo_motion.q[rows], demo_trial.Fd_N[rows], demo_trial.Td7_Nm[rows]
    )
    full = LoadSharingSolver().solve(problem)
    assert np.all(full.status == Status.OK) and full.iterations.max() > 2
    capped = LoadSharingSolver(max_iter=1, max_iter_in=2).solve(problem)
    assert np.all(capped.status == Status.OK)
    assert np.abs(capped.x - full.x).max() <= 1e-12 * np.abs(full.x).max()
    assert np.all(capped.iterations <= 2 + 4)  # ProxSuite's capped steps + a few changes of the active set
    monkeypatch.setattr(sharing, "_active_set", lambda *args: None)  # the active-set method does not end
    stuck = LoadSharingSolver(max_iter=1, max_iter_in=2).solve(problem)
    assert set(stuck.status) == {Status.MAX_ITERATIONS}  # all feasible: slow, not infeasible
    assert np.all(np.isnan(stuck.x))


def test_real_infeasibility_is_infeasible_even_at_the_cap(limb, demo_motion, demo_trial):
    """F43x = 0 and F32x in (100, 101) N cannot hold together (radius: F32 = F43 + a few N)."""
    rows = [0, 400]
    bounds = {"F43x_N": (0.0, 0.0), "F32x_N": (100.0, 101.0)}
    problem = SharingProblemBuilder(limb, bounds=bounds).build_frames(
        demo_motion.q[rows], demo_trial.Fd_N[rows], demo_trial.Td7_Nm[rows]
    )
    for solver in (LoadSharingSolver(), LoadSharingSolver(max_iter=1, max_iter_in=1)):
        t0 = time.perf_counter()
        sol = solver.solve(problem)
        assert time.perf_counter() - t0 < 3.0
        assert set(sol.status) == {Status.INFEASIBLE}


@pytest.mark.parametrize("bad", [np.nan, 1e308])
@pytest.mark.parametrize("bounds", [None, BOUNDS])
def test_non_finite_load_on_one_frame_touches_no_other(limb, demo_motion, demo_trial, bad, bounds):
    rows = list(range(20, 32))
    motion = ph.sub_motion(demo_motion, rows)
    Fd, Td7 = demo_trial.Fd_N[rows].copy(), demo_trial.Td7_Nm[rows]
    clean = multi_actuator(limb, motion, Fd, Td7, bounds=bounds)
    Fd[5] = bad
    r = multi_actuator(limb, motion, Fd, Td7, bounds=bounds)
    assert r.status[5] == "non_finite" and np.all(np.isnan(x_matrix(r)[5])) and np.isnan(r.objective[5])
    others = np.arange(len(rows)) != 5
    assert np.all(r.status[others] == "ok")
    if bounds is None:  # exact, frame by frame: bit for bit
        assert np.array_equal(x_matrix(r)[others], x_matrix(clean)[others])
    else:  # frame 6 starts cold, the others follow it: equal to the solver's tolerance
        assert np.array_equal(x_matrix(r)[:5], x_matrix(clean)[:5])
        assert np.abs(x_matrix(r)[others] - x_matrix(clean)[others]).max() <= 1e-9


# --- dynamics hook (issue E) ------------------------------------------------------------------------


def test_zero_rates_are_the_static_analysis_bit_for_bit(limb, demo_motion, demo_trial, x_default):
    zeros = np.zeros((N_DEMO, limb.model.nv))
    r = multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, velocities=zeros, accelerations=zeros)
    assert np.array_equal(x_matrix(r), x_default)


def test_rates_of_the_wrong_shape_raise(limb, demo_motion, demo_trial):
    with pytest.raises(InvalidParameterError, match="velocities"):
        multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, velocities=np.zeros((3, 15)))


@pytest.mark.parametrize("seed", range(4))
def test_newton_euler_holds_with_the_inertial_wrenches(limb, demo_motion, demo_trial, seed):
    """At a closed configuration with random v (closure-consistent) and a: each bone's Newton–Euler equation."""
    rng = np.random.default_rng(seed)
    k = int(rng.integers(N_DEMO))
    q = ph.perturbed_configuration(limb, demo_motion.q[k], rng.normal(size=3) * [0.01, 0.01, 0.1])
    assert q is not None
    jc = ClosureEvaluator(limb).twist_jacobian_at(q)
    v = scipy.linalg.null_space(jc) @ rng.normal(size=3) * 2.0
    a = rng.normal(size=limb.model.nv) * 5.0
    Fd, Td7 = demo_trial.Fd_N[k], demo_trial.Td7_Nm[k]
    problem = SharingProblemBuilder(limb).build(q, Fd, Td7, velocity=v, acceleration=a)
    x_opt = LoadSharingSolver().solve(problem).x[0]
    for x in (x_opt, problem.x(rng.normal(size=(1, 6)) * 10)[0]):
        w = ph.wrenches_from_vector(x)
        res = newton_euler_residuals(limb, q, v, a, w, Fd, Td7)
        assert max(np.abs(r).max() for r in res.values()) <= ph.tolerance(np.abs(x).max())
        static = ph.equilibrium_residuals(limb, q, w, Fd, Td7)
        assert max(np.abs(r).max() for r in static.values()) > 1e-2  # the inertial wrenches matter here
