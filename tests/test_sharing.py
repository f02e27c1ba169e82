"""Multi-actuator load-sharing QP (spec §5, eqs. 24-26): golden values, KKT, equilibrium, Pinocchio cross-check.

The QP's optimality is checked without ProxSuite's multipliers: feasibility A x = b and a
vanishing reduced gradient Z^T H x (Z a null-space basis of A), and against the exact solution
of the KKT linear system. Equilibrium is checked with the equations written out in ``physics.py``.
"""

from __future__ import annotations

import time

import numpy as np
import physics as ph
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from limbmodel.errors import InvalidParameterError
from limbmodel.names import MULTI_ACTUATOR_JOINTS
from limbmodel.physics.sharing import VARIABLES, SharingProblemBuilder, SharingWeights, multi_actuator
from limbmodel.physics.statics import Statics

N_DEMO = 889
TOL = ph.TOL
COLUMNS = ph.wrench_columns(MULTI_ACTUATOR_JOINTS)

frames = st.integers(0, N_DEMO - 1)
vectors24 = st.lists(st.floats(-100.0, 100.0), min_size=24, max_size=24).map(np.array)
loads = st.lists(st.floats(-20.0, 20.0), min_size=6, max_size=6).map(lambda v: (np.array(v[:3]), np.array(v[3:]) / 10))
positive = st.floats(1e-3, 1e3)


def x_matrix(result) -> np.ndarray:
    """(N, 24) QP vectors of a result, in VARIABLES order."""
    w = result.wrenches
    return np.column_stack([np.concatenate([w.force_N[j], w.torque_Nm[j]], axis=1) for j in MULTI_ACTUATOR_JOINTS])


def spec_objective(x: np.ndarray, w: SharingWeights) -> float:
    """J of spec §5: s1² w1 |F43|² + w2 |T12|² + w3 |T32|² + w4 |T43|² + w5 |T42|²."""
    b = {j: (x[6 * i : 6 * i + 3], x[6 * i + 3 : 6 * i + 6]) for i, j in enumerate(MULTI_ACTUATOR_JOINTS)}
    return float(
        w.s1**2 * w.w1 * b["43"][0] @ b["43"][0]
        + w.w2 * b["12"][1] @ b["12"][1]
        + w.w3 * b["32"][1] @ b["32"][1]
        + w.w4 * b["43"][1] @ b["43"][1]
        + w.w5 * b["42"][1] @ b["42"][1]
    )


def problem_copy(builder, q, Fd, Td7):
    """(H, A, b) of one frame, copied (the builder rewrites its arrays in place on every build)."""
    p = builder.build(q, np.asarray(Fd, float), np.asarray(Td7, float))
    return p.H.copy(), p.A.copy(), p.b.copy()


def kkt_solution(H, A, b, extra=None):
    """Exact solution of the equality-constrained QP's KKT system; ``extra`` = (rows, values) appended to A x = b."""
    if extra is not None:
        A = np.vstack([A, extra[0]])
        b = np.concatenate([b, extra[1]])
    m = A.shape[0]
    kkt = np.block([[H, A.T], [A, np.zeros((m, m))]])
    sol = np.linalg.solve(kkt, np.concatenate([np.zeros(24), b]))
    return sol[:24], sol[24:]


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


# --- the QP is the spec's problem --------------------------------------------------------------


@settings(deadline=None, max_examples=20)
@given(x=vectors24, s1=positive, ws=st.lists(positive, min_size=5, max_size=5))
def test_hessian_is_spec_objective(limb, x, s1, ws):
    w = SharingWeights(s1, *ws)
    H = SharingProblemBuilder(limb, w).H
    assert 0.5 * x @ H @ x == pytest.approx(spec_objective(x, w), rel=1e-12, abs=1e-9)


@settings(deadline=None, max_examples=20)
@given(k=frames, x=vectors24, load=loads)
def test_constraints_are_spec_equilibrium(limb, demo_motion, k, x, load):
    """A x - b is exactly the residual of eqs. (3)-(6), (25)-(26), for any x."""
    Fd, Td7 = load
    q = demo_motion.q[k]
    _, A, b = problem_copy(SharingProblemBuilder(limb), q, Fd, Td7)
    res = ph.stacked_equilibrium(ph.equilibrium_residuals(limb, q, ph.wrenches_from_vector(x), Fd, Td7))
    np.testing.assert_allclose(A @ x - b, res, atol=1e-10)


# --- optimality, checked independently of ProxSuite's multipliers ------------------------------


@pytest.mark.parametrize("k", range(0, N_DEMO, 37))
def test_kkt_conditions(limb, demo_motion, demo_trial, x_default, k):
    H, A, b = problem_copy(SharingProblemBuilder(limb), demo_motion.q[k], demo_trial.Fd_N[k], demo_trial.Td7_Nm[k])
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
    expected = -demo_trial.Fd_N - (p.m2_kg + p.m3_kg + p.m4_kg) * np.array([0.0, 0.0, -9.81])
    np.testing.assert_allclose(multi_default.wrenches.force_N["12"], expected, atol=TOL)


@pytest.mark.parametrize("k", range(0, N_DEMO, 49))
def test_pinocchio_statics_reproduces_qp_wrenches(limb, demo_motion, demo_trial, x_default, k):
    """Feed the QP's F43, T43 back as loop-2 wrench into Statics.joint_wrenches (loop 1 carries nothing).

    The loop-2 cut is c1 = loop2_radius (on the radius, at J_Dr, parallel to frame 7) and
    c2 = loop2_ulna (the Cr chain's tip). Statics applies +lambda at c2 and -lambda at c1, both
    expressed in c1 about its origin. The Cr chain receives from the radius the wrench
    -(F43, T43) (T43 is about J_Dr = c1's origin), so lambda_2 = -(R_0_7^T F43, R_0_7^T T43), lambda_1 = 0.
    """
    q, Fd, Td7 = demo_motion.q[k], demo_trial.Fd_N[k], demo_trial.Td7_Nm[k]
    w = ph.wrenches_from_vector(x_default[k])
    R07 = ph.geometry(limb, q).R07
    F43, T43 = w["43"]
    lam = np.zeros(12)
    lam[6:9], lam[9:12] = -R07.T @ F43, -R07.T @ T43
    statics = Statics(limb)
    statics.update(q, Fd, Td7)
    out = np.zeros((5, 6))
    tau = statics.joint_wrenches(q, lam, out)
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
        f12 = -k * demo_trial.Fd_N - (p.m2_kg + p.m3_kg + p.m4_kg) * np.array([0.0, 0.0, -9.81])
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
    assert np.abs(x[:, i]).max() <= bound + 1e-6
    active = np.abs(x_default[:, i]) > bound
    assert active.sum() > 100  # the bound really binds
    assert np.all(r.objective >= multi_default.objective - 1e-9)  # a constrained minimum is not lower
    builder = SharingProblemBuilder(limb)
    e = np.zeros((1, 24))
    e[0, i] = 1.0
    for k in range(0, N_DEMO, 29):
        H, A, b = problem_copy(builder, demo_motion.q[k], demo_trial.Fd_N[k], demo_trial.Td7_Nm[k])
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
