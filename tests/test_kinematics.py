"""Displacement analysis (docs/conventions.md, bodies to branch): closure residual, its Jacobians, the Newton solver.

Numbers are SI inside (m, rad); the reference file is in the paper's units (mm, deg).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from limbmodel.errors import InvalidParameterError, UnknownCoordinateError
from limbmodel.model.limb import LOOP_CUTS, load
from limbmodel.model.params import PAPER
from limbmodel.names import COORDINATES, DEFAULT_ACTUATORS, INPUTS, TRANSLATIONS
from limbmodel.physics.closure import ClosureEvaluator, closure_jacobian, closure_residual
from limbmodel.physics.kinematics import DisplacementSolver, SolverSettings, solve_displacement
from limbmodel.status import Status

N_DEMO = 889
TOL = 1e-10  # the solver's default closure tolerance (max-abs, m / rad)
TIGHT = SolverSettings(tolerance=1e-12)  # for configurations generated "forward" by the model
ANGLES = tuple(f"theta{i}" for i in range(1, 13))
FAILED = {Status.UNREACHABLE, Status.NO_CONVERGENCE}

seeds = st.integers(0, 2**32 - 1)
frames = st.integers(0, N_DEMO - 1)


def Rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def coord(limb, q: np.ndarray, name: str) -> float:
    return float(q[limb.index(name)])


def unit_scale(limb) -> np.ndarray:
    """Per-entry of q: 1 deg for angles, 1 mm for translations (in SI)."""
    s = np.empty(limb.nq)
    for n in COORDINATES:
        s[limb.index(n)] = 1e-3 if n in TRANSLATIONS else np.deg2rad(1.0)
    return s


def random_q(limb, seed: int) -> np.ndarray:
    """An arbitrary (generally not closed) configuration: angles in [-pi, pi], lengths in [-0.5, 0.5] m."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, limb.nq)
    for n in TRANSLATIONS:
        q[limb.index(n)] = rng.uniform(-0.5, 0.5)
    return q


def fd_residual_jacobian(limb, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    jac = np.zeros((12, limb.nq))
    for i in range(limb.nq):
        e = np.zeros(limb.nq)
        e[i] = h
        jac[:, i] = (closure_residual(limb, q + e) - closure_residual(limb, q - e)) / (2 * h)
    return jac


def cut_placements(limb, q: np.ndarray) -> list[pin.SE3]:
    """c1Mc2 of each loop from plain forward kinematics of the LOOP_CUTS frames (own Data)."""
    model = limb.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    out = []
    for _, f1, f2 in LOOP_CUTS:
        out.append(data.oMf[model.getFrameId(f1)].actInv(data.oMf[model.getFrameId(f2)]))
    return out


def rotation_angles(limb, q: np.ndarray) -> list[float]:
    return [float(np.linalg.norm(pin.log3(m.rotation))) for m in cut_placements(limb, q)]


def free_sigma_min(limb, q: np.ndarray, locked) -> float:
    free = limb.other_indices(locked)
    return float(np.linalg.svd(closure_jacobian(limb, q)[:, free], compute_uv=False)[-1])


# --------------------------------------------------------------------------------------------
# 1. Golden: the demo trial against the independent reference
# --------------------------------------------------------------------------------------------


def test_demo_matches_reference_displacement(demo_motion, reference):
    ref = reference["displacement"]
    assert len(demo_motion) == len(ref) == N_DEMO
    np.testing.assert_allclose(demo_motion.t_s, ref["t_s"], rtol=0, atol=1e-9)
    for name in ANGLES:
        got = np.rad2deg(demo_motion[name])
        err = np.max(np.abs(got - ref[f"{name}_deg"]))
        assert err <= 1e-6, f"{name}: max deviation {err:.3g} deg from the reference"
    err = np.max(np.abs(demo_motion["hD"] * 1e3 - ref["hD_mm"]))
    assert err <= 1e-6, f"hD: max deviation {err:.3g} mm from the reference"


def test_demo_matches_reference_to_solver_precision(demo_motion, reference):
    """Branch tracking leaves the clean demo where it was: within 1e-8 deg / mm of the reference."""
    ref = reference["displacement"]
    for name in ANGLES:
        assert np.max(np.abs(np.rad2deg(demo_motion[name]) - ref[f"{name}_deg"])) <= 1e-8, name
    assert np.max(np.abs(demo_motion["hD"] * 1e3 - ref["hD_mm"])) <= 1e-8


def test_demo_frames_all_ok_and_closed(limb, demo_trial, demo_motion):
    assert demo_motion.status.tolist() == [Status.OK] * N_DEMO
    assert np.all(demo_motion.ok)
    assert demo_motion.locked == INPUTS and demo_motion.r1z_m == 0.0
    assert np.all(np.isfinite(demo_motion.q))
    assert np.max(demo_motion.closure_residual) <= TOL
    # the locked inputs are exactly the trial's
    np.testing.assert_array_equal(demo_motion.q[:, limb.indices(INPUTS)], demo_trial.inputs)
    # independent recomputation, frame by frame
    recomputed = np.array([np.max(np.abs(closure_residual(limb, q))) for q in demo_motion.q])
    assert np.max(recomputed) <= TOL
    np.testing.assert_allclose(recomputed, demo_motion.closure_residual, rtol=0, atol=1e-15)


@pytest.mark.parametrize("k", [0, 137, 494, 666, N_DEMO - 1])
def test_closed_demo_frame_satisfies_the_spec_loop_equations(limb, demo_motion, k):
    """Residual zero means the loops of docs/conventions.md close, checked on frames, not on FrameAnchor."""
    q = demo_motion.q[k]
    th11, th12 = coord(limb, q, "theta11"), coord(limb, q, "theta12")
    radius = limb.frame_placement(q, "radius")  # frame 7 at J_B
    # loop 1: R_0_7 = Rz(-theta12) Rx(90 deg) Rz(-theta11); J_E = J_B + R_0_7 r_BE = r1
    np.testing.assert_allclose(radius.rotation, Rz(-th12) @ Rx(np.pi / 2) @ Rz(-th11), rtol=0, atol=1e-9)
    j_e = radius.translation + radius.rotation @ PAPER.r7_BE
    r1 = [coord(limb, q, "r1x"), coord(limb, q, "r1y"), 0.0]
    np.testing.assert_allclose(j_e, r1, rtol=0, atol=1e-10)
    np.testing.assert_allclose(limb.frame_placement(q, "wrist_z_link").translation, r1, rtol=0, atol=1e-10)
    # loop 2: frame 18's origin is J_Dr = J_B + R_0_7 r_BD, and R_0_19 = R_0_7
    ulna_side = limb.frame_placement(q, "loop2_ulna")
    np.testing.assert_allclose(
        ulna_side.translation, radius.translation + radius.rotation @ PAPER.r7_BD, rtol=0, atol=1e-10
    )
    np.testing.assert_allclose(ulna_side.rotation, radius.rotation, rtol=0, atol=1e-9)


# --------------------------------------------------------------------------------------------
# 2. Jacobians
# --------------------------------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(seed=seeds)
def test_closure_jacobian_matches_finite_differences_off_the_manifold(limb, seed):
    q = random_q(limb, seed)
    # log6 is not differentiable at a rotation by pi; keep well away from it
    assume(max(rotation_angles(limb, q)) < 2.9)
    r = closure_residual(limb, q)
    assert np.max(np.abs(r)) > 1e-3  # genuinely not closed
    exact = closure_jacobian(limb, q)
    fd = fd_residual_jacobian(limb, q)
    err = np.abs(exact - fd)
    assert np.all(err <= 1e-7 * (1 + np.abs(fd))), f"max |J - J_fd| = {err.max():.3g}"


@settings(max_examples=60, deadline=None)
@given(k=frames, seed=seeds)
def test_closure_jacobian_matches_finite_differences_near_closed_configurations(limb, demo_motion, k, seed):
    rng = np.random.default_rng(seed)
    q0 = demo_motion.q[k]
    for q in (q0, q0 + 5.0 * unit_scale(limb) * rng.uniform(-1, 1, limb.nq)):  # on it, and 5 deg / 5 mm off
        exact = closure_jacobian(limb, q)
        fd = fd_residual_jacobian(limb, q)
        assert np.max(np.abs(exact - fd)) <= 1e-7, f"max |J - J_fd| = {np.max(np.abs(exact - fd)):.3g}"
    # the Jacobian is not trivially zero/identity-like: some entries are of order 1
    assert np.max(np.abs(exact)) > 0.1


def test_finite_difference_check_is_sensitive(limb, demo_motion):
    """Swapping two columns of the exact Jacobian is detected at the tolerance used above."""
    q = demo_motion.q[100]
    exact = closure_jacobian(limb, q)
    fd = fd_residual_jacobian(limb, q)
    i, j = limb.index("theta4"), limb.index("theta6")
    wrong = exact.copy()
    wrong[:, [i, j]] = wrong[:, [j, i]]
    assert np.max(np.abs(wrong - fd)) > 1e-3


@settings(max_examples=20, deadline=None)
@given(k=frames)
def test_twist_jacobian_equals_exact_jacobian_when_closed(limb, demo_motion, k):
    ev = ClosureEvaluator(limb)
    ev.evaluate(demo_motion.q[k], with_jacobian=True)
    np.testing.assert_allclose(ev.twist_jacobian, ev.jacobian, rtol=0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=seeds)
def test_twist_jacobian_is_relative_twist_of_cut_frames(limb, seed):
    """Rows of each loop = X(c1Mc2) J2 - J1 (LOCAL frame Jacobians), and = FD of c1Mc2 via log6."""
    q = random_q(limb, seed)
    ev = ClosureEvaluator(limb)
    ev.evaluate(q, with_jacobian=True)
    jt = ev.twist_jacobian.copy()
    model = limb.model
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    placements = cut_placements(limb, q)
    h = 1e-6
    for k, (name, f1, f2) in enumerate(LOOP_CUTS):
        rows = slice(6 * k, 6 * k + 6)
        id1, id2 = model.getFrameId(f1), model.getFrameId(f2)
        j1 = pin.getFrameJacobian(model, data, id1, pin.LOCAL)
        j2 = pin.getFrameJacobian(model, data, id2, pin.LOCAL)
        c1Mc2 = data.oMf[id1].actInv(data.oMf[id2])
        expected = c1Mc2.action @ j2 - j1
        np.testing.assert_allclose(jt[rows], expected, rtol=0, atol=1e-12, err_msg=name)
        # independent: body velocity of c1Mc2 by central differences, mapped into frame 1
        fd = np.zeros((6, limb.nq))
        for i in range(limb.nq):
            e = np.zeros(limb.nq)
            e[i] = h
            plus = pin.log6(placements[k].actInv(cut_placements(limb, q + e)[k])).vector
            minus = pin.log6(placements[k].actInv(cut_placements(limb, q - e)[k])).vector
            fd[:, i] = placements[k].action @ ((plus - minus) / (2 * h))
        np.testing.assert_allclose(jt[rows], fd, rtol=0, atol=1e-8, err_msg=name)


# --------------------------------------------------------------------------------------------
# 3. Round trips
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("perturbed", "amplitude_deg"),
    [
        # elbow flexion, shoulder and radioulnar rotation: well conditioned over the whole demo
        (("theta1", "theta7", "theta9"), 3.0),
        # the shoulder: badly conditioned (fold at theta11 ~ -69.2 deg); 0.2 deg moves theta11 by ~15 deg
        (DEFAULT_ACTUATORS, 0.2),
    ],
)
@settings(max_examples=100, deadline=None)
@given(k=frames, seed=seeds)
def test_round_trip_from_inputs_recovers_forward_configuration(limb, demo_motion, perturbed, amplitude_deg, k, seed):
    rng = np.random.default_rng(seed)
    q_demo = demo_motion.q[k]
    forward = DisplacementSolver(limb, locked=perturbed, settings=TIGHT)
    offsets = np.deg2rad(amplitude_deg) * rng.uniform(-1, 1, 3)
    generated = forward.solve(q_demo, q_demo[forward.locked_idx] + offsets)
    # near a fold a perturbed shoulder may have no closed configuration at all
    assume(generated.status == Status.OK)
    q_true = generated.q
    assert np.max(np.abs(closure_residual(limb, q_true))) <= 1e-12
    np.testing.assert_array_equal(q_true[forward.locked_idx], q_demo[forward.locked_idx] + offsets)
    inputs = q_true[limb.indices(INPUTS)]
    assert np.max(np.abs(inputs - q_demo[limb.indices(INPUTS)])) > 1e-4  # a genuinely new configuration

    # solve back from the inputs alone, starting from the neighbouring demo frame
    sol = DisplacementSolver(limb).solve(q_demo, inputs)
    assert sol.status == Status.OK
    assert sol.residual <= TOL
    assert np.max(np.abs(closure_residual(limb, sol.q))) <= TOL
    for name in COORDINATES:
        got, want = coord(limb, sol.q, name), coord(limb, q_true, name)
        assert abs(got - want) <= 1e-8, f"{name}: recovered {got!r}, generated {want!r}"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    locked=st.lists(st.sampled_from(COORDINATES), min_size=3, max_size=3, unique=True),
    k=frames,
    seed=seeds,
)
def test_any_three_locked_coordinates_solve(limb, demo_motion, locked, k, seed):
    """With any regular choice of 3 locked coordinates the solver finds the closed configuration."""
    q_demo = demo_motion.q[k]
    sigma = free_sigma_min(limb, q_demo, locked)
    assume(sigma > 1e-3)  # many triples are structurally singular (sigma ~ 1e-17): excluded
    solver = DisplacementSolver(limb, locked=locked, settings=TIGHT)
    assert solver.locked == tuple(locked)
    reference = solver.solve(q_demo, q_demo[solver.locked_idx])  # polish the demo frame to 1e-12
    assert reference.status == Status.OK
    rng = np.random.default_rng(seed)
    guess = reference.q.copy()
    # start up to 1 deg / 1 mm off, less where the closure is worse conditioned (Newton's basin shrinks with
    # sigma_min; a neighbouring solution of (theta12, theta6, r1y) lies ~1 deg away at sigma_min 1.4e-3)
    amplitude = min(1.0, sigma / 0.01)
    guess[solver.free_idx] += amplitude * (unit_scale(limb) * rng.uniform(-1, 1, limb.nq))[solver.free_idx]
    sol = solver.solve(guess, reference.q[solver.locked_idx])
    assert sol.status == Status.OK
    assert sol.residual <= 1e-12
    np.testing.assert_array_equal(sol.q[solver.locked_idx], reference.q[solver.locked_idx])
    err = np.max(np.abs(sol.q - reference.q))
    assert err <= 1e-8, f"locked {locked}: recovered configuration off by {err:.3g} (sigma_min {sigma:.2g})"
    # the trajectory version does the same on a short run
    values = np.tile(reference.q[solver.locked_idx], (2, 1))
    motion = solve_displacement(limb, values, locked=locked, q0=guess, settings=TIGHT)
    assert motion.locked == tuple(locked)
    assert motion.ok.all() and np.max(np.abs(motion.q - reference.q)) <= 1e-8


# --------------------------------------------------------------------------------------------
# 4. Bad input
# --------------------------------------------------------------------------------------------


def test_unreachable_frames_are_flagged_and_the_run_recovers(limb, demo_trial):
    n = 60
    good = solve_displacement(limb, demo_trial.inputs[:n], demo_trial.t_s[:n])
    inputs = demo_trial.inputs[:n].copy()
    inputs[:3, 0] = 2.0  # wrist 2 m away: out of reach, on the very first frames
    inputs[20:25, 0] = 2.0
    inputs[40:42, 1] = -1.5
    inputs[50, 2] = np.nan  # a non-number on one frame
    bad_frames = np.zeros(n, bool)
    bad_frames[[0, 1, 2, 20, 21, 22, 23, 24, 40, 41, 50]] = True
    motion = solve_displacement(limb, inputs, demo_trial.t_s[:n])

    assert set(motion.status[bad_frames]) <= FAILED
    assert np.all(np.isnan(motion.q[bad_frames]))
    assert np.all(np.isnan(motion["theta4"][bad_frames]))
    assert not np.any(motion.ok[bad_frames])
    assert np.all(motion.closure_residual[bad_frames & np.isfinite(inputs).all(1)] > TOL)
    assert not np.any(motion.closure_residual[bad_frames] <= TOL)  # NaN input: NaN residual, never "closed"
    # every other frame is solved, to the same configuration as the clean run
    assert motion.status[~bad_frames].tolist() == [Status.OK] * int((~bad_frames).sum())
    assert np.max(motion.closure_residual[~bad_frames]) <= TOL
    np.testing.assert_allclose(motion.q[~bad_frames], good.q[~bad_frames], rtol=0, atol=1e-8)


def test_single_frame_out_of_reach(limb, demo_motion):
    q = demo_motion.q[0]
    sol = DisplacementSolver(limb).solve(q, [2.0, 0.3, np.deg2rad(-93.5)])
    assert sol.status == Status.UNREACHABLE
    assert sol.residual > TOL


@settings(max_examples=150, deadline=None)
@given(seed=seeds, radius=st.floats(0.0, 1.3), angle=st.floats(-np.pi, np.pi), theta11=st.floats(-np.pi, np.pi))
@pytest.mark.slow
def test_unreachable_means_beyond_reach_and_nothing_else(limb, seed, radius, angle, theta11):
    """'unreachable' is the reach test alone (wrist farther than humerus + radius); a Newton stall from a bad
    guess at a reachable wrist is 'no_convergence'."""
    assume(abs(radius - 1.0) > 1e-9)  # on the boundary itself cos/sin rounding decides either way
    solver = DisplacementSolver(limb)
    reach = solver.length_m
    inputs = np.array([radius * reach * np.cos(angle), radius * reach * np.sin(angle), theta11])
    sol = solver.solve(random_q(limb, seed), inputs)
    assert (sol.status == Status.UNREACHABLE) == (radius > 1.0)
    assert sol.status in (Status.OK, Status.UNREACHABLE, Status.NO_CONVERGENCE)
    if sol.status != Status.OK:
        assert sol.residual > TOL


@pytest.mark.parametrize(("fraction", "theta11"), [(0.98, 1.0), (0.995, 0.0)])
def test_damped_step_stall_is_no_convergence(limb, demo_trial, demo_motion, fraction, theta11):
    """A wrist within reach (98 %, 99.5 % of it) that no posture near the demo's attains: Newton stalls before
    its iteration cap. That is 'no_convergence' (it used to be 'unreachable', a second meaning for the
    workspace boundary, which the reach test alone decides)."""
    solver = DisplacementSolver(limb)
    direction = demo_trial.inputs[0, :2] / np.linalg.norm(demo_trial.inputs[0, :2])
    inputs = np.r_[fraction * solver.length_m * direction, theta11]
    assert solver.reachable(inputs)
    sol = solver.solve(demo_motion.q[0], inputs)
    assert sol.status == Status.NO_CONVERGENCE
    assert sol.iterations < solver.settings.max_iterations  # the stall, not the cap
    assert sol.residual > 1e-4


@pytest.mark.parametrize("bad", ["elbow", "Theta1", "r1z", ""])
def test_unknown_locked_coordinate(limb, bad):
    with pytest.raises(UnknownCoordinateError) as info:
        DisplacementSolver(limb, locked=("theta1", "theta2", bad))
    message = str(info.value)
    assert repr(bad) in message or f"'{bad}'" in message
    for name in COORDINATES:
        assert name in message
    assert info.value.valid == COORDINATES
    with pytest.raises(UnknownCoordinateError):
        solve_displacement(limb, np.zeros((2, 3)), locked=("theta1", bad, "theta3"))


def test_unknown_coordinate_elsewhere(limb, demo_motion):
    with pytest.raises(UnknownCoordinateError, match="theta13"):
        limb.index("theta13")
    with pytest.raises(UnknownCoordinateError, match="valid coordinates are: theta1, theta2"):
        demo_motion["theta13"]


@pytest.mark.parametrize(
    "locked",
    [
        ("theta1", "theta1", "theta2"),
        ("r1x", "r1y", "r1x"),
        ("theta1", "theta2"),
        ("theta1", "theta2", "theta3", "theta4"),
        (),
    ],
)
def test_invalid_locked_sets(limb, locked):
    with pytest.raises(InvalidParameterError, match="3 distinct"):
        DisplacementSolver(limb, locked=locked)
    with pytest.raises(InvalidParameterError):
        solve_displacement(limb, np.zeros((2, 3)), locked=locked)


@pytest.mark.parametrize("shape", [(5, 2), (5, 4), (1, 6), (5, 1), (0, 3)])
def test_wrong_locked_values_shape_for_a_trial(limb, demo_trial, shape):
    values = np.resize(demo_trial.inputs[:5], shape)
    with pytest.raises(InvalidParameterError, match=r"\(N, 3\)"):
        solve_displacement(limb, values)


@pytest.mark.parametrize("values", [[0.279], 0.279, [0.279, 0.301], [[0.279, 0.301, -1.63]] * 2])
def test_wrong_locked_values_shape_for_one_frame(limb, demo_motion, values):
    # without a shape check, [0.279] and 0.279 would be broadcast to all three inputs and "solved"
    with pytest.raises(InvalidParameterError):
        DisplacementSolver(limb).solve(demo_motion.q[0], values)


def test_wrong_locked_values_ndim_for_a_trial(limb, demo_trial):
    with pytest.raises(InvalidParameterError):
        solve_displacement(limb, demo_trial.inputs[:5, :, None])


def test_invalid_solver_settings():
    for kwargs in ({"tolerance": 0.0}, {"tolerance": -1e-10}, {"max_iterations": 0}, {"max_backtracks": -1}):
        with pytest.raises(InvalidParameterError):
            SolverSettings(**kwargs)


# --------------------------------------------------------------------------------------------
# 4b. Conditioning of the closure
# --------------------------------------------------------------------------------------------


def scaled_free_jacobian(limb, q: np.ndarray, length_m: float) -> np.ndarray:
    """Independent: finite-difference Jacobian, translational rows / L, length columns * L, free columns."""
    jac = fd_residual_jacobian(limb, q)
    rows = np.r_[0:3, 6:9]
    jac[rows] /= length_m
    for n in TRANSLATIONS:
        jac[:, limb.index(n)] *= length_m
    return jac[:, limb.other_indices(INPUTS)]


@pytest.mark.parametrize("k", [0, 250, 494, N_DEMO - 1])
def test_closure_cond_is_the_scaled_condition_number(limb, demo_motion, k):
    length = DisplacementSolver(limb).length_m
    want = np.linalg.cond(scaled_free_jacobian(limb, demo_motion.q[k], length), np.inf)
    assert demo_motion.closure_cond[k] == pytest.approx(want, rel=1e-5)


def test_closure_cond_per_frame_and_unit_free(demo_trial, demo_motion):
    """Finite on every demo frame; and the same on a limb twice as large in every length (same angles)."""
    cond = demo_motion.closure_cond
    assert cond.shape == (N_DEMO,) and np.all(np.isfinite(cond)) and np.all(cond >= 1.0)
    assert np.ptp(cond) > 1.0  # it varies with the posture
    p = PAPER
    big = replace(p, **{f: 2.0 * getattr(p, f) for f in ("r3_AB", "r3_AC", "r3_2m", "r7_BD", "r7_BE", "r7_3m")},
                  r15_CD=2.0 * p.r15_CD, r15_4m=2.0 * p.r15_4m)  # fmt: skip
    n = 50
    inputs = demo_trial.inputs[:n] * np.array([2.0, 2.0, 1.0])
    motion = solve_displacement(load(big), inputs)
    assert motion.ok.all()
    for name in ANGLES:
        np.testing.assert_allclose(motion[name], demo_motion[name][:n], rtol=0, atol=1e-8)
    np.testing.assert_allclose(motion.closure_cond, cond[:n], rtol=1e-6)


def test_closure_cond_is_nan_on_failed_frames(limb, demo_trial):
    inputs = demo_trial.inputs[:6].copy()
    inputs[2, 0] = 2.0
    inputs[4, 2] = np.nan
    motion = solve_displacement(limb, inputs)
    assert np.isnan(motion.closure_cond[[2, 4]]).all() and np.isfinite(motion.closure_cond[[0, 1, 3, 5]]).all()


# --------------------------------------------------------------------------------------------
# 5. r1z: the height of the robot plane
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def raised_limb():
    return load(r1z_m=0.01)


def test_set_r1z_is_absolute_and_matches_load(limb, demo_motion):
    fresh = load()
    q = demo_motion.q[300]
    fresh.set_r1z(0.01)
    fresh.set_r1z(0.01)  # not cumulative
    assert fresh.r1z_m == 0.01
    np.testing.assert_allclose(closure_residual(fresh, q), closure_residual(load(r1z_m=0.01), q), rtol=0, atol=0)
    # the plane moved up by 1 cm: at an r1z = 0 closed frame, loop 1's robot-side cut frame sits 1 cm
    # below the ground-side one (log6(c1Mc2), linear part in frame 1 = frame 0 orientation)
    r = closure_residual(fresh, q)
    np.testing.assert_allclose(r[:3], [0, 0, -0.01], rtol=0, atol=1e-12)
    assert np.max(np.abs(r[3:6])) <= TOL
    assert np.max(np.abs(r[6:])) <= TOL  # loop 2 does not care
    fresh.set_r1z(0.0)
    assert np.max(np.abs(closure_residual(fresh, q))) <= TOL
    assert limb.r1z_m == 0.0  # the shared fixture is untouched


@settings(max_examples=40, deadline=None)
@given(k=frames, seed=seeds)
def test_r1z_round_trip(limb, raised_limb, demo_motion, k, seed):
    rng = np.random.default_rng(seed)
    q_demo = demo_motion.q[k]
    perturbed = ("theta1", "theta7", "theta9")
    forward = DisplacementSolver(raised_limb, locked=perturbed, settings=TIGHT)
    generated = forward.solve(q_demo, q_demo[forward.locked_idx] + np.deg2rad(2.0) * rng.uniform(-1, 1, 3))
    assert generated.status == Status.OK
    q_true = generated.q
    inputs = q_true[raised_limb.indices(INPUTS)]
    # the wrist J_E is on the raised plane: (r1x, r1y, r1z)
    j_e = raised_limb.frame_placement(q_true, "wrist_z_link").translation
    np.testing.assert_allclose(j_e, [inputs[0], inputs[1], 0.01], rtol=0, atol=1e-11)

    motion = solve_displacement(raised_limb, np.tile(inputs, (3, 1)), q0=q_demo)
    assert motion.r1z_m == 0.01
    assert motion.ok.all() and np.max(motion.closure_residual) <= TOL
    for name in COORDINATES:
        err = np.max(np.abs(motion[name] - coord(raised_limb, q_true, name)))
        assert err <= 1e-8, f"{name} off by {err:.3g}"
    # the same inputs at r1z = 0 give a different (shifted) configuration
    flat = DisplacementSolver(limb).solve(q_demo, inputs)
    assert flat.status == Status.OK
    assert np.max(np.abs(flat.q - q_true)) > 1e-3
    assert limb.r1z_m == 0.0


# --------------------------------------------------------------------------------------------
# 6. Continuation: the anatomical branch
# --------------------------------------------------------------------------------------------


def test_demo_stays_on_the_anatomical_branch(limb, demo_motion):
    hd_mm = demo_motion["hD"] * 1e3
    assert np.max(np.abs(hd_mm)) < 5.0
    assert abs(hd_mm[0] - 0.64) < 0.01  # the natural posture's h_D (docs/conventions.md)
    first = np.rad2deg(demo_motion.q[0])
    natural = dict(zip(ANGLES, (6.0, 91.1, -85.7, -95.8, 5.8, -9.6, -95.0, 10.3, -9.7, -4.6, -93.5, 91.0), strict=True))
    for name, value in natural.items():
        assert abs(first[limb.index(name)] - value) < 0.1, name
    # continuous at 100 Hz: no branch jump, no 360 deg wrap
    steps = np.abs(np.diff(demo_motion.q, axis=0))
    angle_idx = limb.indices(ANGLES)
    assert np.max(steps[:, angle_idx]) < np.deg2rad(1.0)
    assert np.max(steps[:, limb.index("hD")]) < 0.05e-3
    # every angle stays in (-180, 180] deg
    assert np.max(np.abs(np.rad2deg(demo_motion.q[:, angle_idx]))) < 180.0


def test_continuation_does_not_depend_on_how_far_the_first_guess_was(limb, demo_trial, demo_motion):
    """q0 converges to the same frame-0 solution, so every later frame must be the same too."""
    n = 10
    q0 = demo_motion.q[0].copy()
    offsets_deg = {
        "theta1": 12.5, "theta2": 14.0, "theta3": -3.5, "theta4": 17.5, "theta5": 18.0,
        "theta7": -7.0, "theta8": -37.0, "theta10": -12.0, "theta12": 26.0,
    }  # fmt: skip
    for name, value in offsets_deg.items():
        q0[limb.index(name)] += np.deg2rad(value)
    motion = solve_displacement(limb, demo_trial.inputs[:n], q0=q0)
    assert motion.ok.all()
    np.testing.assert_allclose(motion.q[0], demo_motion.q[0], rtol=0, atol=1e-8)  # holds
    assert np.max(np.abs(motion["hD"])) < 5e-3  # fails: hD alternates 0.64, 8.19, 0.57, 8.96 ... mm
    np.testing.assert_allclose(motion.q, demo_motion.q[:n], rtol=0, atol=1e-8)
