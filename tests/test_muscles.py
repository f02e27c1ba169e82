"""Muscle sets, path geometry and the muscle-driven analysis (limbmodel.muscles): each check can fail."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from physics import equilibrium_system, sub_motion

import limbmodel
from limbmodel.errors import InvalidParameterError, MuscleFormatError
from limbmodel.model.params import PAPER
from limbmodel.muscles.analysis import MuscleDrivenRun, muscle_driven
from limbmodel.muscles.geometry import MuscleGeometry
from limbmodel.muscles.muscleset import default_muscles, muscles_from_toml, read_muscles
from limbmodel.muscles.optimization import SOSettings, kkt_ok, kkt_residuals
from limbmodel.physics.statics import frame_chunks
from limbmodel.status import Status

REQUIRED = (
    "BIClong", "BICshort", "BRA", "BRD", "TRIlong", "TRIlat", "TRImed", "ANC", "PT", "PQ", "SUP",
    "DELT1", "DELT2", "DELT3", "PECM1", "PECM2", "PECM3", "LAT1", "LAT2", "LAT3", "TMAJ",
    "SUPSP", "INFSP", "SUBSC", "TMIN", "CORB",
)  # fmt: skip
BONE_JOINT = {"humerus": "humerus", "radius": "radius", "ulna": "ulna"}


@pytest.fixture(scope="module")
def muscles():
    return default_muscles()


@pytest.fixture(scope="module")
def frames(demo_motion):
    """Every 40th frame of the demo motion (23 frames)."""
    return sub_motion(demo_motion, slice(0, None, 40))


@pytest.fixture(scope="module")
def short(limb, demo_motion, demo_trial):
    """The muscle-driven analysis of the demo's first 120 frames, with its run (for λ)."""
    motion = sub_motion(demo_motion, slice(0, 120))
    run = MuscleDrivenRun(limb, motion, demo_trial.Fd_N[:120], demo_trial.Td7_Nm[:120])
    for rows, _ in frame_chunks(len(motion)):
        run.add(rows, run.cut_tree(rows))
    return motion, run, run.result()


# --- the muscle set file ---------------------------------------------------------------------------------------


def test_default_set_has_the_issue_muscles_on_the_right_bones(muscles):
    assert set(REQUIRED) <= set(muscles.names)
    by_name = {m.name: m for m in muscles}
    assert by_name["BIClong"].bones[0] == "ground" and by_name["BIClong"].bones[-1] == "radius"
    assert by_name["BRA"].bones[-1] == "ulna" and by_name["BRD"].bones[-1] == "radius"
    for head in ("TRIlong", "TRIlat", "TRImed"):
        assert by_name[head].bones[-1] == "ulna"
    assert by_name["ANC"].bones == ("humerus", "ulna")
    for shoulder in ("DELT1", "PECM1", "LAT1", "TMAJ", "SUPSP", "INFSP", "SUBSC", "TMIN", "CORB"):
        assert set(by_name[shoulder].bones) == {"ground", "humerus"}
    assert set(by_name["PQ"].bones) == {"radius", "ulna"}
    assert all(m.max_isometric_force_N > 0 for m in muscles)
    assert "citation" in muscles.source and "Holzbaur" in muscles.source["citation"]


def test_default_set_is_registered_anatomically(muscles):
    """Frame 3: +x lateral (J_C -> J_B), +y anterior; biceps runs in front of the humerus, triceps behind it."""
    by_name = {m.name: m for m in muscles}
    front = [p.position_m[1] for p in by_name["BICshort"].points if p.bone == "humerus"]
    back = [p.position_m[1] for p in by_name["TRImed"].points if p.bone == "humerus"]
    assert min(front) > max(back)
    elbow_y = 0.5 * (PAPER.r3_AB + PAPER.r3_AC)[1]
    assert np.mean(front) > elbow_y - 0.02 > np.mean(back)


def _toml(points: str, extra: str = "", name: str = "M1", force: str = "100.0") -> str:
    return f'[[muscles]]\nname = "{name}"\nmax_isometric_force_N = {force}\n{extra}points = [{points}]\n'


GOOD = '{ bone = "humerus", position_mm = [0, 10, -100] }, { bone = "ulna", position_mm = [0, -5, -30] }'


def test_reader_round_trip(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text(_toml(GOOD))
    ms = read_muscles(path)
    assert ms.names == ("M1",)
    np.testing.assert_allclose(ms.muscles[0].points[1].position_m, [0.0, -0.005, -0.03])


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[[muscles]\n", "not valid TOML"),
        (_toml('{ bone = "femur", position_mm = [0, 0, 0] }, ' + GOOD), "unknown bone 'femur'"),
        (_toml('{ bone = "humerus", position_mm = [0, 0, 0] }'), "two or more points"),
        (_toml(GOOD, force="-3"), "finite number > 0"),
        (_toml(GOOD, force='"big"'), "finite number > 0"),
        (_toml(GOOD) + _toml(GOOD), "appears twice"),
        (_toml(GOOD, extra="colour = 1\n"), "unknown key"),
        (_toml('{ bone = "humerus", position_mm = [0, 0] }, ' + GOOD), "3 finite numbers"),
        (
            _toml('{ bone = "humerus", position_mm = [0, 0, 1] }, { bone = "humerus", position_mm = [0, 0, 2] }'),
            "one bone",
        ),
        (_toml(GOOD, name="1bad"), "letters, digits"),
        ("title = 'x'\n", "unknown key"),
        ("", "at least one [[muscles]]"),
    ],
)
def test_reader_rejects_bad_files_with_the_file_and_muscle_named(tmp_path, text, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(MuscleFormatError) as err:
        read_muscles(path)
    assert str(path) in str(err.value) and fragment in str(err.value)


def test_reader_missing_file(tmp_path):
    with pytest.raises(MuscleFormatError, match="no such muscle set file"):
        read_muscles(tmp_path / "nothing.toml")


def test_subject_scaling_carries_points_with_the_bones(muscles):
    subject = limbmodel.model.subject.subject_parameters({"upper_arm_scale": 1.1, "forearm_scale": 0.9, "mass_kg": 60})
    scaled = muscles.for_limb(subject)
    for a, b in zip(muscles, scaled, strict=True):
        assert b.max_isometric_force_N == pytest.approx(a.max_isometric_force_N * (60 / 75) ** (2 / 3))
        for p, s in zip(a.points, b.points, strict=True):
            factor = 1.1 if p.bone in ("ground", "humerus") else 0.9
            np.testing.assert_allclose(s.position_m, factor * p.position_m, atol=1e-12)
    assert muscles.for_limb(PAPER) is muscles


# --- geometry ----------------------------------------------------------------------------------------------------


def test_moment_arms_equal_finite_differences_of_lengths(limb, muscles, frames):
    geometry = MuscleGeometry(limb, muscles)
    geo = geometry.evaluate(frames.q)
    np.testing.assert_allclose(geo.lengths_m, geometry.lengths(frames.q), atol=1e-15)
    h, worst = 1e-6, 0.0
    for t in range(0, len(frames.q), 4):
        for j in range(limb.nq):
            qp, qm = frames.q[t].copy(), frames.q[t].copy()
            qp[j] += h
            qm[j] -= h
            fd = -(geometry.lengths(qp) - geometry.lengths(qm))[0] / (2 * h)
            worst = max(worst, float(np.abs(fd - geo.moment_arms[t, :, j]).max()))
    assert worst < 1e-9  # m; central differences' truncation is ~h² · L''' ≈ 1e-12 m


def test_geometry_refuses_a_set_on_other_bones(limb, muscles):
    subject = limbmodel.model.subject.subject_parameters({"forearm_scale": 1.2})
    with pytest.raises(InvalidParameterError, match="for_limb"):
        MuscleGeometry(limb, muscles.for_limb(subject))


# --- static optimization ----------------------------------------------------------------------------------------


def test_every_frame_is_ok_with_kkt_verified(short):
    motion, run, res = short
    assert (res.status == "ok").all(), set(res.status)
    assert np.nanmax(res.primal_residual) < 1e-9 and np.nanmax(res.dual_residual) < 1e-9
    assert ((res.activations >= -1e-12) & (res.activations <= 1 + 1e-12)).all()
    np.testing.assert_allclose(res.forces_N, res.activations * res.max_forces_N)
    assert res.reserve_coordinates == ()  # the default set spans every coordinate outside the radioulnar loop


def _point_forces(limb, muscles, q, forces_N):
    """Independently: per bone, the muscle forces (f, x) it receives at q, from Pinocchio's placements only."""
    out = {"humerus": [], "radius": [], "ulna": [], "ground": []}
    for m, tension in zip(muscles, forces_N, strict=True):
        xs = []
        for p in m.points:
            if p.bone == "ground":
                xs.append(p.position_m)
            else:
                placement = limb.frame_placement(q, BONE_JOINT[p.bone])
                xs.append(placement.translation + placement.rotation @ p.position_m)
        for k in range(len(xs) - 1):
            u = (xs[k + 1] - xs[k]) / np.linalg.norm(xs[k + 1] - xs[k])
            out[m.points[k].bone].append((tension * u, xs[k]))
            out[m.points[k + 1].bone].append((-tension * u, xs[k + 1]))
    return out


def test_every_bone_is_in_equilibrium_with_the_muscle_forces(limb, muscles, short, demo_trial):
    """Spec eqs. (3)-(8) with F13 = T13 = 0 plus each muscle's pull on each bone, from placements alone."""
    motion, run, res = short
    worst = 0.0
    for t in range(0, len(motion), 17):
        q = motion.q[t]
        joints = ("12", "32", "42", "43")
        x = np.concatenate([np.r_[res.wrenches.force_N[j][t], res.wrenches.torque_Nm[j][t]] for j in joints])
        x = np.r_[x, np.zeros(6)]
        M, b = equilibrium_system(limb, q, demo_trial.Fd_N[t], demo_trial.Td7_Nm[t])
        residual = (M @ x - b).reshape(6, 3)
        about = {
            "humerus": limb.frame_placement(q, "humerus").translation,
            "ulna": limb.frame_placement(q, "ulna").translation,
            "radius": limb.frame_placement(q, "radius").translation,
        }  # J_A, J_C, J_B
        pulls = _point_forces(limb, muscles, q, res.forces_N[t])
        for k, bone in enumerate(("humerus", "ulna", "radius")):
            residual[2 * k] += sum((f for f, _ in pulls[bone]), np.zeros(3))
            residual[2 * k + 1] += sum((np.cross(xp - about[bone], f) for f, xp in pulls[bone]), np.zeros(3))
        scale = max(1.0, float(np.abs(x).max()))
        worst = max(worst, float(np.abs(residual).max()) / scale)
    assert worst < 1e-10
    np.testing.assert_allclose(run.robot_plane_wrenches[np.isfinite(run.robot_plane_wrenches[:, 0])], 0.0, atol=1e-9)


def test_the_optimum_is_the_optimum(limb, short):
    """An independent solver (SciPy's trust-constr) on the same frame finds no lower cost within the bounds."""
    from scipy.optimize import Bounds, LinearConstraint, minimize

    motion, run, res = short
    p = run.problem
    t = 30
    tree = run.cut_tree(slice(t, t + 1))
    A, b = p.equations(tree, p.geometry.evaluate(motion.q[t : t + 1]))
    n = A.shape[2]
    lower = np.r_[np.zeros(p.nm), np.full(n - p.nm, -np.inf)]
    upper = np.r_[np.ones(p.nm), np.full(n - p.nm, np.inf)]
    H = np.diag(p.hessian_diagonal)
    sol = minimize(
        lambda z: 0.5 * z @ H @ z, np.r_[np.full(p.nm, 0.05), np.zeros(n - p.nm)], jac=lambda z: H @ z,
        hess=lambda z: H, method="trust-constr", constraints=[LinearConstraint(A[0], b[0], b[0])],
        bounds=Bounds(lower, upper), options={"gtol": 1e-12, "xtol": 1e-14, "maxiter": 5000},
    )  # fmt: skip
    assert np.abs(A[0] @ sol.x - b[0]).max() < 1e-6
    assert res.objective[t] <= sol.fun * (1 + 1e-6) + 1e-12
    assert res.objective[t] == pytest.approx(sol.fun, rel=1e-4)


def test_kkt_check_can_fail(short):
    """The KKT check rejects a perturbed solution: it is a real test."""
    motion, run, res = short
    p = run.problem
    tree = run.cut_tree(slice(5, 6))
    A, b = p.equations(tree, p.geometry.evaluate(motion.q[5:6]))
    sol = run.qp.solve(A[0], b[0])
    H = np.diag(p.hessian_diagonal)
    assert kkt_ok(kkt_residuals(H, A[0], b[0], sol.z, sol.y, sol.nu, p.nm))
    z = sol.z.copy()
    z[0] += 1e-6
    assert not kkt_ok(kkt_residuals(H, A[0], b[0], z, sol.y, sol.nu, p.nm))


def test_a_load_beyond_the_muscles_is_proven_infeasible(limb, demo_trial, short):
    motion = sub_motion(short[0], slice(0, 3))
    res = muscle_driven(limb, motion, demo_trial.Fd_N[:3], demo_trial.Td7_Nm[:3], load_scale=1e4)
    assert (res.status == Status.INFEASIBLE).all()
    assert np.isnan(res.forces_N).all() and np.isnan(res.wrenches.force_N["12"]).all()


def test_reserves_take_what_no_muscle_spans_and_are_flagged(limb, demo_trial, short):
    """Elbow muscles only: reserves on θ1-θ3 carry the shoulder, and every frame says reserve_dominated."""
    elbow = muscles_from_toml(
        "\n".join(
            _toml(pts, name=n, force="800")
            for n, pts in (
                ("flexor", GOOD),
                ("extensor", '{ bone = "humerus", position_mm = [0, -20, -150] }, '
                             '{ bone = "ulna", position_mm = [0, -20, 20] }'),
                ("pronator", '{ bone = "humerus", position_mm = [-30, 0, -290] }, '
                             '{ bone = "radius", position_mm = [10, 10, -120] }'),
                ("supinator", '{ bone = "ulna", position_mm = [10, -10, -40] }, '
                              '{ bone = "radius", position_mm = [-10, 15, -50] }'),
            )
        ),
        "<elbow>",
    )  # fmt: skip
    motion = sub_motion(short[0], slice(0, 5))
    res = muscle_driven(limb, motion, demo_trial.Fd_N[:5], demo_trial.Td7_Nm[:5], muscles=elbow)
    assert res.reserve_coordinates == ("theta1", "theta2", "theta3")
    assert set(res.status) <= {"reserve_dominated", "infeasible"}
    df = res.to_dataframe()
    assert "reserve_theta1_Nm" in df.columns


def test_settings_are_checked():
    with pytest.raises(InvalidParameterError, match="p = 2"):
        SOSettings(exponent=3.0)
    with pytest.raises(InvalidParameterError, match="reserve_weight"):
        SOSettings(reserve_weight=0.0)


def test_columns_are_the_issue_names(short):
    motion, run, res = short
    df = res.to_dataframe()
    assert list(df.columns[:4]) == ["t_s", "DELT1_force_N", "DELT1_activation", "DELT1_length_mm"]
    assert list(df.columns[-5:]) == ["objective", "status", "primal_residual", "dual_residual", "iterations"]
    w = res.wrenches_dataframe()
    assert list(w.columns[1:4]) == ["F12x_N", "F12y_N", "F12z_N"] and w.columns[-1] == "status"
    assert "T43z_Nm" in w.columns and "F13x_N" not in w.columns


def test_non_ok_motion_frames_keep_their_status(limb, demo_trial, short):
    motion = sub_motion(short[0], slice(0, 4))
    status = motion.status.copy()
    status[1] = Status.NO_CONVERGENCE
    motion = dataclasses.replace(motion, status=status)
    res = muscle_driven(limb, motion, demo_trial.Fd_N[:4], demo_trial.Td7_Nm[:4])
    assert list(res.status) == ["ok", "no_convergence", "ok", "ok"]
    assert np.isnan(res.forces_N[1]).all()


def test_power_balances_along_the_trial(limb, short, demo_trial):
    """Along the closed-loop motion the frictionless joints and the loop do no work, so the muscles' power
    −Σ Fᵢ L̇ᵢ equals the rate of the potential (gravity and the robot force at fixed F_d) minus the robot
    torque's power T_d·ω; checked by central differences between frames (error O(Δt²))."""
    from physics import potential_terms
    from scipy.spatial.transform import Rotation

    motion, run, res = short
    worst = 0.0
    for t in range(5, len(motion) - 1, 11):
        v_next, r_next = potential_terms(limb, motion.q[t + 1], demo_trial.Fd_N[t])
        v_prev, r_prev = potential_terms(limb, motion.q[t - 1], demo_trial.Fd_N[t])
        _, r_now = potential_terms(limb, motion.q[t], demo_trial.Fd_N[t])
        turn = Rotation.from_matrix(r_next @ r_prev.T).as_rotvec()  # ω · 2Δt, frame 0
        robot_torque = r_now @ demo_trial.Td7_Nm[t]
        muscles = -res.forces_N[t] @ (res.lengths_m[t + 1] - res.lengths_m[t - 1])
        external = (v_next - v_prev) - robot_torque @ turn
        scale = np.abs(res.forces_N[t] @ np.abs(res.lengths_m[t + 1] - res.lengths_m[t - 1])) + abs(v_next - v_prev)
        worst = max(worst, abs(muscles - external) / scale)
    assert worst < 1e-3  # central differences at Δt = 10 ms; a sign or lever error is O(1)


def test_dynamic_analysis_is_ok_and_differs_from_static(limb, demo_trial, short):
    from limbmodel.physics.rates import solve_rates

    motion = short[0]
    rates = solve_rates(limb, motion)
    dyn = muscle_driven(limb, motion, demo_trial.Fd_N[:120], demo_trial.Td7_Nm[:120],
                        velocities=rates.velocity, accelerations=rates.acceleration)  # fmt: skip
    ok = dyn.status == "ok"
    assert ok.sum() >= 110
    assert np.nanmax(np.abs(dyn.forces_N[ok] - short[2].forces_N[ok])) > 1e-6  # inertia changes the forces


SOURCE_ARMS = Path(__file__).parent / "data" / "source_elbow_moment_arms.csv"
SOURCE_TOLERANCE_MM = 6.0
"""|ours − source| bound on the elbow-flexion moment arms over 45–105° of flexion. Justified by what moves them:
the registration scales the forearm by 1.10–1.11 (+2.5 mm on a 25 mm arm) and turns the elbow axis by a few
degrees; the source's moving path points (biceps) are dropped; its wrapping (triceps over the olecranon) is
absent here. Measured: at most 3.6 mm (biceps), 4.2 mm (pronator teres), 5.4 mm (triceps, at 105°), 1.4 mm (BRA),
0.6 mm (BRD)."""


def _closed_loop_flexion_arms(limb, geometry, flexion_deg: float) -> np.ndarray:
    """Flexion moment arms −dL/dφ (m; flexors positive) along the radioulnar loop's motion about the elbow axis,
    φ = −θ7 (θ7 turns about X13 = −e, medial), humerus and θ9 fixed at the natural posture, wrist free: the
    loop's other coordinates follow by the loop-2 closure (Newton)."""
    from limbmodel.model.limb import NATURAL_POSTURE
    from limbmodel.physics.closure import closure_jacobian, closure_residual

    free = limb.indices(["theta4", "theta5", "theta6", "theta8", "hD", "theta10"])
    i7 = limb.index("theta7")
    q = limb.natural_posture(0.0, 0.0, NATURAL_POSTURE["theta11"])
    q[i7] = -np.deg2rad(flexion_deg)
    for _ in range(50):
        r = closure_residual(limb, q)[6:]
        if np.abs(r).max() < 1e-13:
            break
        q[free] -= np.linalg.lstsq(closure_jacobian(limb, q)[6:][:, free], r, rcond=None)[0]
    assert np.abs(closure_residual(limb, q)[6:]).max() < 1e-12
    J = closure_jacobian(limb, q)[6:]
    follow = np.linalg.solve(J[:, free], -J[:, i7])  # dq_free/dθ7 on the loop
    R = geometry.evaluate(q[None]).moment_arms[0]
    return -(R[:, i7] + R[:, free] @ follow)  # R·(dq/dθ7) = −dL/dθ7 = dL/dφ


def test_elbow_moment_arms_match_the_source_model(limb, muscles):
    lines = [line for line in SOURCE_ARMS.read_text().splitlines() if not line.startswith("#")]
    source = np.genfromtxt(lines, delimiter=",", names=True)
    geometry = MuscleGeometry(limb, muscles)
    worst = {}
    for row in source:
        if not 45 <= row["flexion_deg"] <= 105:
            continue
        ours = _closed_loop_flexion_arms(limb, geometry, float(row["flexion_deg"]))
        for name in ("BIClong", "BICshort", "BRA", "BRD", "TRIlong", "TRIlat", "TRImed", "PT"):
            diff = abs(ours[muscles.names.index(name)] * 1e3 - row[f"{name}_mm"])
            worst[name] = max(worst.get(name, 0.0), diff)
    assert max(worst.values()) < SOURCE_TOLERANCE_MM, worst


SOURCE_ANC = Path(__file__).parent / "data" / "source_anconeus_moment_arms.csv"


def test_anconeus_is_a_small_elbow_extensor(limb, muscles):
    """ANC's flexion moment arm along the loop is an extensor's, a few mm to about 1 cm over 0–120° (measured
    −2.3 mm at 0°, −10.1 mm at 60°, −6.7 mm at 120°), and within SOURCE_TOLERANCE_MM of its source's straight
    line over 45–105° (measured 3.2 mm at 45°: the registered path reaches its peak arm ~20° later)."""
    lines = [line for line in SOURCE_ANC.read_text().splitlines() if not line.startswith("#")]
    source = np.genfromtxt(lines, delimiter=",", names=True)
    geometry = MuscleGeometry(limb, muscles)
    i = muscles.names.index("ANC")
    for row in source:
        ours_mm = _closed_loop_flexion_arms(limb, geometry, float(row["flexion_deg"]))[i] * 1e3
        assert -15.0 < ours_mm < -1.0, (row["flexion_deg"], ours_mm)
        if 45 <= row["flexion_deg"] <= 105:
            assert abs(ours_mm - row["ANC_mm"]) < SOURCE_TOLERANCE_MM, (row["flexion_deg"], ours_mm)
