"""Input rates, closed-loop velocities and accelerations, the low-pass filter and the damping model.

Independent of any reference file: the truth comes from the constraints themselves, from
finite differences of the solved motion and from analytic inputs.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from limbmodel.errors import InvalidParameterError, UnknownCoordinateError
from limbmodel.io.writers import write_accelerations, write_velocities
from limbmodel.masks import contiguous_runs
from limbmodel.names import COORDINATES, TRANSLATIONS
from limbmodel.physics.closure import ClosureEvaluator
from limbmodel.physics.damping import DampingCoefficients, damping_torque
from limbmodel.physics.kinematics import DisplacementSolver, SolverSettings, solve_displacement
from limbmodel.physics.rates import (
    MIN_SPLINE_FRAMES,
    RatesSolver,
    input_rates,
    solve_rates,
)
from limbmodel.signal.filters import lowpass, lowpass_gain, lowpass_padding
from limbmodel.status import Status

TOL = 1e-10  # the constraint residuals the rates must reach (m/s, rad/s; m/s², rad/s²)
STEP_S = 0.01  # sampling step of the synthetic trial (100 Hz, as the demo)
OMEGA = 2 * np.pi / 2.0  # angular frequency of the synthetic inputs, rad/s
FINE_S = 1e-3  # step of the five-point finite differences that give the true rates
TIGHT = SolverSettings(tolerance=1e-13)


@pytest.fixture(scope="module")
def rates(limb, demo_motion):
    return solve_rates(limb, demo_motion)


def synthetic_inputs(x0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Smooth analytic inputs around the demo's first frame: r1x, r1y (m) and theta11 (rad), (N, 3)."""
    s, c = np.sin(OMEGA * t), np.cos(OMEGA * t)
    return np.column_stack([x0[0] + 0.02 * s, x0[1] + 0.02 * (1 - c), x0[2] + 0.4 * s])


@pytest.fixture(scope="module")
def synthetic(limb, demo_trial):
    """A 2-s trial at 100 Hz with sinusoidal inputs, solved tightly, and its rates."""
    x0 = demo_trial.inputs[0]
    t = np.arange(201) * STEP_S
    motion = solve_displacement(limb, synthetic_inputs(x0, t), t, settings=TIGHT)
    assert motion.ok.all()
    return x0, motion, solve_rates(limb, motion)


def true_rates(limb, x0, motion, k: int) -> tuple[np.ndarray, np.ndarray]:
    """q̇ and q̈ at frame k from five-point differences of closures solved at t_k + j·FINE_S (analytic inputs)."""
    solver = DisplacementSolver(limb, settings=TIGHT)
    qs = []
    for j in (-2, -1, 0, 1, 2):
        sol = solver.solve(motion.q[k], synthetic_inputs(x0, np.array([motion.t_s[k] + j * FINE_S]))[0])
        assert sol.status == Status.OK
        qs.append(sol.q)
    q = np.array(qs)
    qd = (q[0] - 8 * q[1] + 8 * q[3] - q[4]) / (12 * FINE_S)
    qdd = (-q[0] + 16 * q[1] - 30 * q[2] + 16 * q[3] - q[4]) / (12 * FINE_S**2)
    return qd, qdd


def drift_by_finite_differences(evaluator: ClosureEvaluator, q: np.ndarray, v: np.ndarray, h: float = 1e-5):
    """J̇ q̇ as the central difference of J along q̇ (independent of Pinocchio's acceleration terms)."""
    jp = evaluator.twist_jacobian_at(q + h * v).copy()
    jm = evaluator.twist_jacobian_at(q - h * v).copy()
    return (jp - jm) / (2 * h) @ v


# --- constraints -------------------------------------------------------------------------------


def test_reported_residuals_are_pinocchios_at_the_solved_rates(limb, demo_motion, rates):
    """Pinocchio re-run at every frame's (q, q̇, q̈): its J q̇ and J q̈ + J̇ q̇ are the reported residuals."""
    import pinocchio as pin

    model, data = limb.model, limb.model.createData()
    errors = np.zeros((len(demo_motion), 2, 12))
    for k in range(len(demo_motion)):
        pin.forwardKinematics(model, data, demo_motion.q[k], rates.velocity[k], rates.acceleration[k])
        for c, closure in enumerate(limb.closures):
            cd = closure.model.createData()
            closure.model.calc(model, data, cd)
            errors[k, 0, 6 * c : 6 * c + 6] = cd.constraint_velocity_error
            errors[k, 1, 6 * c : 6 * c + 6] = cd.constraint_acceleration_error
    pinocchio_residuals = np.abs(errors).max(axis=2)
    assert pinocchio_residuals.max() <= TOL
    np.testing.assert_allclose(rates.velocity_residual, pinocchio_residuals[:, 0], rtol=0, atol=1e-13)
    np.testing.assert_allclose(rates.acceleration_residual, pinocchio_residuals[:, 1], rtol=0, atol=1e-12)


def test_demo_rates_satisfy_the_velocity_and_acceleration_constraints(limb, demo_motion, rates):
    assert rates.status.tolist() == [Status.OK] * len(demo_motion)
    assert rates.velocity_residual.max() <= TOL and rates.acceleration_residual.max() <= TOL
    evaluator = ClosureEvaluator(limb)
    for k in range(0, len(demo_motion), 37):
        q, v, a = demo_motion.q[k], rates.velocity[k], rates.acceleration[k]
        jt = evaluator.twist_jacobian_at(q).copy()
        assert np.abs(jt @ v).max() <= TOL
        drift = drift_by_finite_differences(evaluator, q, v)
        assert np.abs(jt @ a + drift).max() <= 1e-9  # d/dt (J q̇) = J q̈ + J̇ q̇ = 0
    # the check can fail: the drift is far above its tolerance, so a missing or flipped drift shows
    assert np.abs(drift).max() > 1e-3


def test_velocity_constraint_stays_zero_along_the_motion(limb, demo_motion, rates):
    """d/dt (J(q(t)) q̇) = 0 with J differentiated along the sampled motion (central differences in time)."""
    evaluator = ClosureEvaluator(limb)
    jt = np.array([evaluator.twist_jacobian_at(q).copy() for q in demo_motion.q])
    dt = np.diff(demo_motion.t_s)[0]
    k = np.arange(1, len(demo_motion) - 1)
    jdot = (jt[k + 1] - jt[k - 1]) / (2 * dt)
    drift = np.einsum("kij,kj->ki", jdot, rates.velocity[k])
    constraint = drift + np.einsum("kij,kj->ki", jt[k], rates.acceleration[k])
    assert np.abs(constraint).max() <= 1e-5  # the O(dt²) error of the time differences
    assert np.abs(drift).max() > 5e-2  # ... which is far below the drift itself


def test_rates_with_other_locked_coordinates_agree(limb, demo_motion, rates):
    """Any 3 locked coordinates: prescribing the shoulder's spline rates gives the same closed-loop rates."""
    shoulder = dataclasses.replace(demo_motion, locked=("theta1", "theta2", "theta3"))
    other = solve_rates(limb, shoulder)
    assert other.ok.all() and other.velocity_residual.max() <= TOL and other.acceleration_residual.max() <= TOL
    # Both are splines of the same smooth motion, of different coordinates. Near θ11 ≈ −69.2° the
    # shoulder-locked mechanism is singular (docs/conventions.md) and amplifies the splines' differences.
    inner = np.zeros(len(demo_motion), bool)
    inner[5:-5] = True
    regular = inner & (np.abs(np.rad2deg(demo_motion["theta11"]) + 69.2) > 1.0)
    assert np.abs(other.velocity - rates.velocity)[inner].max() <= 1e-7
    assert np.abs(other.acceleration - rates.acceleration)[regular].max() <= 1e-3
    assert np.abs(other.acceleration - rates.acceleration)[inner].max() > 2e-3  # the singularity shows


# --- against the truth ---------------------------------------------------------------------------


def test_rates_match_finite_differences_of_a_smooth_motion(limb, synthetic):
    """Spline rates vs five-point differences of closures solved at analytic inputs (the truth)."""
    x0, motion, rates = synthetic
    assert rates.velocity_residual.max() <= TOL and rates.acceleration_residual.max() <= TOL
    # A cubic spline's second derivative errs by about h²/12 · max|x⁗| = h²ω²/12 · max|ẍ| (7.6e-4 here);
    # its first derivative is far better at the knots of a uniform grid. Ends: the not-a-knot cubic.
    acc_bound = STEP_S**2 * OMEGA**2 / 12 * np.abs(rates.acceleration).max()
    for k in (*range(10, 191, 20), 0, 1, 199, 200):
        qd, qdd = true_rates(limb, x0, motion, k)
        end = k < 3 or k > 197
        assert np.abs(rates.velocity[k] - qd).max() <= (2e-6 if end else 5e-8)
        assert np.abs(rates.acceleration[k] - qdd).max() <= (1.5 if end else 1.0) * acc_bound


def test_rates_match_central_differences_of_the_sampled_motion(synthetic):
    x0, motion, rates = synthetic
    q, h = motion.q, STEP_S
    k = np.arange(1, len(motion) - 1)
    qd = (q[k + 1] - q[k - 1]) / (2 * h)
    qdd = (q[k + 1] - 2 * q[k] + q[k - 1]) / h**2
    # central differences err by h²/6 · |x⃛| and h²/12 · |x⁗|, about h²ω²/6 of the rate itself
    scale = h**2 * OMEGA**2 / 6
    assert np.abs(qd - rates.velocity[k]).max() <= 1.2 * scale * np.abs(rates.velocity).max()
    assert np.abs(qdd - rates.acceleration[k]).max() <= 1.2 * scale * np.abs(rates.acceleration).max()


def test_input_rates_match_analytic_derivatives():
    h, t = STEP_S, np.arange(301) * STEP_S
    amplitude, omega = np.array([1.0, 0.1]), np.array([OMEGA, 2 * OMEGA])
    x = amplitude * np.sin(omega * t[:, None])
    xd_true = amplitude * omega * np.cos(omega * t[:, None])
    xdd_true = -amplitude * omega**2 * np.sin(omega * t[:, None])
    xd, xdd = input_rates(t, x)
    # The spline's classic errors at the knots of a uniform grid: h⁴/180 · |x⁽⁵⁾| and h²/12 · |x⁗|.
    fourth, fifth = amplitude * omega**4, amplitude * omega**5
    inner = slice(20, -20)
    assert np.all(np.abs(xd - xd_true)[inner].max(axis=0) <= 1.1 * h**4 / 180 * fifth)
    assert np.all(np.abs(xdd - xdd_true)[inner].max(axis=0) <= 1.01 * h**2 / 12 * fourth)
    # the not-a-knot ends lose an order or so
    assert np.all(np.abs(xd - xd_true).max(axis=0) <= h**3 * fourth)
    assert np.all(np.abs(xdd - xdd_true).max(axis=0) <= h * fourth / 10)
    # non-uniform sampling: the spline handles it
    rng = np.random.default_rng(1)
    tu = np.sort(np.concatenate([[0.0, 3.0], rng.uniform(0, 3, 299)]))
    xd, xdd = input_rates(tu, np.sin(OMEGA * tu)[:, None])
    assert np.abs(xd[:, 0] - OMEGA * np.cos(OMEGA * tu))[5:-5].max() <= 1e-4


def _relative_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_slowing_time_scales_the_rates(limb, demo_motion, rates):
    """t → 100 t scales q̇ by 1/100 and q̈ by 1/10⁴, to round-off."""
    k = np.arange(len(demo_motion))
    fast = solve_rates(limb, dataclasses.replace(demo_motion, t_s=k / 128))  # exactly representable times
    slow = solve_rates(limb, dataclasses.replace(demo_motion, t_s=k * (100 / 128)))
    assert _relative_error(slow.velocity * 100.0, fast.velocity) <= 1e-14
    assert _relative_error(slow.acceleration * 1e4, fast.acceleration) <= 1e-12
    # The demo's own times 0.01·k are not exact: 100·t rounds by ~1e-13 s, which the second derivative
    # amplifies by about 1/(ω·h) per difference.
    slow = solve_rates(limb, dataclasses.replace(demo_motion, t_s=demo_motion.t_s * 100.0))
    assert _relative_error(slow.velocity * 100.0, rates.velocity) <= 1e-12
    assert _relative_error(slow.acceleration * 1e4, rates.acceleration) <= 1e-9


# --- the low-pass filter ---------------------------------------------------------------------------


def _amplitude_phase(t: np.ndarray, y: np.ndarray, f_hz: float) -> tuple[float, float]:
    """Least-squares amplitude and phase (rad) of y's component sin(2π f t + phase)."""
    basis = np.column_stack([np.sin(2 * np.pi * f_hz * t), np.cos(2 * np.pi * f_hz * t), np.ones_like(t)])
    s, c, _ = np.linalg.lstsq(basis, y, rcond=None)[0]
    return float(np.hypot(s, c)), float(np.arctan2(c, s))


@pytest.mark.parametrize("cutoff_hz", [6.0, 10.0])
def test_lowpass_passes_1_hz_attenuates_20_hz_without_lag(cutoff_hz):
    fs = 100.0
    t = np.arange(1001) / fs
    y = lowpass(t, np.sin(2 * np.pi * 1.0 * t) + np.sin(2 * np.pi * 20.0 * t), cutoff_hz)
    inner = slice(200, -200)  # away from the ends
    for f in (1.0, 20.0):
        gain, phase = _amplitude_phase(t[inner], y[inner], f)
        assert gain == pytest.approx(float(lowpass_gain(f, cutoff_hz, fs)), abs=1e-6)
        assert abs(phase) <= 1e-6  # zero lag
    assert _amplitude_phase(t[inner], y[inner], 1.0)[0] > 0.999
    assert _amplitude_phase(t[inner], y[inner], 20.0)[0] < (0.03 if cutoff_hz == 6.0 else 0.2)
    # lowpass_hz is the -3 dB point of the combined (two-pass) filter
    gain, _ = _amplitude_phase(t[inner], lowpass(t, np.sin(2 * np.pi * cutoff_hz * t), cutoff_hz)[inner], cutoff_hz)
    assert gain == pytest.approx(2**-0.5, abs=1e-6)


def test_lowpass_keeps_a_ramp_at_the_ends():
    """The padding outlasts the filter's start-up transient: a straight line passes unchanged, ends included."""
    t = np.arange(200) * STEP_S
    y = lowpass(t, 0.3 + 2.0 * t, 6.0)
    assert np.abs(y - (0.3 + 2.0 * t)).max() <= 1e-6 * 2.0


def test_lowpass_only_smooths_the_rates(limb, demo_motion, rates):
    filtered = solve_rates(limb, demo_motion, lowpass_hz=6.0)
    assert filtered.ok.all() and filtered.lowpass_hz == 6.0
    assert filtered.velocity_residual.max() <= TOL and filtered.acceleration_residual.max() <= TOL
    inner = slice(lowpass_padding(6.0, 100.0), -lowpass_padding(6.0, 100.0))
    # the demo's inputs are smooth and far below 6 Hz: filtering changes the rates little
    assert np.abs(filtered.velocity - rates.velocity)[inner].max() <= 1e-4
    assert np.abs(filtered.acceleration - rates.acceleration)[inner].max() <= 5e-3


@pytest.mark.parametrize("cutoff", [0.0, -1.0, 50.0, 80.0, float("nan"), "six"])
def test_lowpass_cutoff_outside_the_valid_range_is_refused(limb, demo_motion, cutoff):
    with pytest.raises(InvalidParameterError, match=r"0 < lowpass_hz < 50 Hz"):
        solve_rates(limb, demo_motion, lowpass_hz=cutoff)


def test_lowpass_refuses_non_uniform_sampling(limb, demo_motion):
    t = demo_motion.t_s.copy()
    t[400:] += 0.004
    uneven = dataclasses.replace(demo_motion, t_s=t)
    with pytest.raises(InvalidParameterError, match="uniform sampling"):
        solve_rates(limb, uneven, lowpass_hz=6.0)
    assert solve_rates(limb, uneven).ok.all()  # the spline alone is fine


def test_too_short_trials_are_refused(limb, demo_motion):
    short = dataclasses.replace(
        demo_motion,
        t_s=demo_motion.t_s[:3],
        q=demo_motion.q[:3],
        status=demo_motion.status[:3],
        closure_residual=demo_motion.closure_residual[:3],
        iterations=demo_motion.iterations[:3],
    )
    with pytest.raises(InvalidParameterError, match="at least 4"):
        solve_rates(limb, short)
    n = 30
    medium = dataclasses.replace(short, t_s=demo_motion.t_s[:n], q=demo_motion.q[:n], status=demo_motion.status[:n])
    assert solve_rates(limb, medium).ok.all()
    with pytest.raises(InvalidParameterError, match=f"at least {lowpass_padding(6.0, 100.0) + 1} samples"):
        solve_rates(limb, medium, lowpass_hz=6.0)


# --- failed frames -----------------------------------------------------------------------------


def test_failed_frames_split_the_trial_into_runs(limb, demo_motion, rates):
    q, status = demo_motion.q.copy(), demo_motion.status.astype(object)
    bad = [300, 304, 305, 600]  # leaves a run of 3 good frames (301-303) between two failures
    q[bad] = np.nan
    status[bad] = Status.NO_CONVERGENCE
    broken = dataclasses.replace(demo_motion, q=q, status=status.astype(str))
    out = solve_rates(limb, broken)
    assert out.status[bad].tolist() == [Status.NO_CONVERGENCE] * len(bad)
    assert out.status[301:304].tolist() == [Status.SHORT_RUN] * 3
    not_ok = ~out.ok
    assert not_ok.sum() == len(bad) + 3
    assert np.isnan(out.velocity[not_ok]).all() and np.isnan(out.acceleration[not_ok]).all()
    assert np.isnan(out.velocity_residual[not_ok]).all()
    assert out.velocity_residual[out.ok].max() <= TOL and out.acceleration_residual[out.ok].max() <= TOL
    # away from the gaps, each run's spline gives the rates of the whole trial
    far = np.ones(len(out), bool)
    for b in bad:
        far[max(b - 20, 0) : b + 21] = False
    assert np.abs(out.velocity[far] - rates.velocity[far]).max() <= 1e-8
    assert np.abs(out.acceleration[far] - rates.acceleration[far]).max() <= 1e-6
    assert MIN_SPLINE_FRAMES == 4


# --- result object and files ---------------------------------------------------------------------


def test_rates_by_coordinate_name(limb, rates):
    v, a = rates["theta4"]
    i = limb.index("theta4")
    assert np.array_equal(v, rates.velocity[:, i]) and np.array_equal(a, rates.acceleration[:, i])
    with pytest.raises(UnknownCoordinateError, match="theta13.*valid coordinates"):
        rates["theta13"]


def test_rates_files_round_trip(tmp_path, limb, rates):
    write_velocities(tmp_path / "velocities.csv", rates)
    write_accelerations(tmp_path / "accelerations.csv", rates)
    for name, per, residual, order in (
        ("velocities", "s", "velocity_residual", 0),
        ("accelerations", "s2", "acceleration_residual", 1),
    ):
        d = np.genfromtxt(tmp_path / f"{name}.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
        units = {c: "mm" if c in TRANSLATIONS else "deg" for c in COORDINATES}
        assert list(d.dtype.names) == ["t_s", *[f"{c}_{units[c]}_{per}" for c in COORDINATES], residual, "status"]
        np.testing.assert_allclose(d["t_s"], rates.t_s, atol=1e-9)
        for c in COORDINATES:
            si = rates[c][order]
            scale = 1e3 if c in TRANSLATIONS else 180 / np.pi
            np.testing.assert_allclose(d[f"{c}_{units[c]}_{per}"], si * scale, atol=1e-9)
        assert (d["status"] == "ok").all()
        np.testing.assert_allclose(d[residual], getattr(rates, residual), rtol=1e-3, atol=1e-300)


# --- damping -------------------------------------------------------------------------------------


def test_damping_torque_opposes_velocity_in_pinocchio_order(limb, rates):
    damping = DampingCoefficients.parse(" theta4 = 0.02, hD=3,theta9=0.01")
    assert damping.coefficients == {"theta4": 0.02, "theta9": 0.01, "hD": 3.0}
    assert DampingCoefficients.parse(str(damping)) == damping
    tau = damping_torque(limb, damping, rates.velocity)
    assert tau.shape == rates.velocity.shape
    for name, b in (("theta4", 0.02), ("theta9", 0.01), ("hD", 3.0), ("theta1", 0.0), ("r1x", 0.0)):
        np.testing.assert_array_equal(tau[:, limb.index(name)], -b * rates[name][0])
    assert np.all(damping_torque(limb, DampingCoefficients(), rates.velocity) == 0.0)
    assert not DampingCoefficients.parse("") and damping


@pytest.mark.parametrize(
    ("text", "error", "message"),
    [
        ("theta13=0.1", UnknownCoordinateError, "valid coordinates are: theta1"),
        ("theta4", InvalidParameterError, "COORDINATE=VALUE"),
        ("theta4=", InvalidParameterError, "COORDINATE=VALUE"),
        ("theta4=abc", InvalidParameterError, "must be a number"),
        ("theta4=-0.1", InvalidParameterError, r"finite and >= 0 \(N·m·s/rad\)"),
        ("hD=inf", InvalidParameterError, r"finite and >= 0 \(N·s/m\)"),
        ("theta4=0.1,theta4=0.2", InvalidParameterError, "given twice"),
    ],
)
def test_bad_damping_is_refused_clearly(text, error, message):
    with pytest.raises(error, match=message):
        DampingCoefficients.parse(text)


def test_a_non_finite_frame_is_never_ok(limb, demo_motion, monkeypatch):
    """A frame whose rates come out non-finite (e.g. an exactly singular J_free) is 'non_finite' and NaN."""
    solve_frames = RatesSolver.solve_frames

    def solve_with_one_singular_frame(self, q, locked_velocity, locked_acceleration):
        v, a, vr, ar = solve_frames(self, q, locked_velocity, locked_acceleration)
        a[100, 3] = np.inf  # frame 100 of the demo's one run of good frames
        return v, a, vr, ar

    assert demo_motion.ok.all()
    monkeypatch.setattr(RatesSolver, "solve_frames", solve_with_one_singular_frame)
    out = solve_rates(limb, demo_motion)
    assert out.status[100] == Status.NON_FINITE and (out.status != Status.OK).sum() == 1
    assert np.isnan(out.velocity[100]).all() and np.isnan(out.acceleration[100]).all()
    assert np.isnan(out.acceleration_residual[100])


@pytest.mark.parametrize(
    ("t", "x", "message"),
    [
        (np.arange(10.0), np.zeros((9, 3)), "one row per sample time"),
        (np.arange(3.0), np.zeros((3, 3)), "at least 4"),
        (np.array([0.0, 1.0, 1.0, 2.0, 3.0]), np.zeros((5, 3)), "increase strictly"),
        (np.arange(5.0), np.full((5, 3), np.nan), "finite"),
    ],
)
def test_bad_input_rate_arguments_are_refused(t, x, message):
    with pytest.raises(InvalidParameterError, match=message):
        input_rates(t, x)


def test_motion_of_another_robot_plane_is_refused(limb, demo_motion):
    with pytest.raises(InvalidParameterError, match="r1z"):
        solve_rates(limb, dataclasses.replace(demo_motion, r1z_m=0.05))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(failed=st.sets(st.integers(0, 119), max_size=12))
def test_any_pattern_of_failed_frames_gives_consistent_statuses(limb, demo_motion, failed):
    n = 120
    q, status = demo_motion.q[:n].copy(), demo_motion.status[:n].astype(object)
    bad = sorted(failed)
    q[bad] = np.nan
    status[bad] = Status.NO_CONVERGENCE
    motion = dataclasses.replace(
        demo_motion, t_s=demo_motion.t_s[:n], q=q, status=status.astype(str), closure_residual=np.zeros(n)
    )
    out = solve_rates(limb, motion)
    good = np.ones(n, bool)
    good[bad] = False
    for start, stop in contiguous_runs(good):
        expected = Status.OK if stop - start >= MIN_SPLINE_FRAMES else Status.SHORT_RUN
        assert out.status[start:stop].tolist() == [expected] * (stop - start)
    assert out.status[bad].tolist() == [Status.NO_CONVERGENCE] * len(bad)
    assert np.isnan(out.velocity[~out.ok]).all() and np.isnan(out.acceleration[~out.ok]).all()
    assert np.isfinite(out.velocity[out.ok]).all() and np.isfinite(out.acceleration[out.ok]).all()
    assert np.all(out.velocity_residual[out.ok] <= TOL) and np.all(out.acceleration_residual[out.ok] <= TOL)
