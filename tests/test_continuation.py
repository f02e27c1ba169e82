"""Branch tracking in the displacement analysis (conventions): one assembly branch, continuous angles, isolated frames.

A corrupted input sample must not move the other frames to another assembly branch nor make the angles wind
by 360°: every other frame comes out as in the clean trial, and the corrupted frame is either flagged (NaN
numbers) or solved on the same branch, which an independent fine-stepped walk of the inputs confirms.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

import limbmodel
from limbmodel.cli import main
from limbmodel.names import TRANSLATIONS
from limbmodel.physics.closure import closure_residual
from limbmodel.physics.kinematics import DisplacementSolver, SolverSettings, natural_home, solve_displacement
from limbmodel.status import Status

ANGLES = tuple(f"theta{i}" for i in range(1, 13))
FREE_ANGLES = tuple(a for a in ANGLES if a != "theta11")
TOL = 1e-10
SAME_DEG = 1e-6  # "the same frame": angles within 1e-6 deg, h_D within 1e-6 mm
FLAGGED = {Status.BRANCH_JUMP, Status.NO_CONVERGENCE}
DATA = Path(limbmodel.__file__).parent / "data"
DEMO_TRIAL, REFERENCE_DIR = DATA / "paper_like_trial.csv", DATA / "paper_like_reference"


def wrapped_deg(x_rad: np.ndarray) -> np.ndarray:
    """Angle differences in deg, wrapped into [-180, 180)."""
    return (np.rad2deg(x_rad) + 180.0) % 360.0 - 180.0


def assert_same_frames(limb, got, want, frames: np.ndarray) -> None:
    """The frames (a boolean mask) are ok in both and agree: angles within SAME_DEG deg, h_D within SAME_DEG mm."""
    assert got.status[frames].tolist() == [Status.OK] * int(frames.sum())
    assert want.status[frames].tolist() == [Status.OK] * int(frames.sum())
    ang = limb.indices(ANGLES)
    d_ang = np.max(np.abs(np.rad2deg(got.q[frames][:, ang] - want.q[frames][:, ang])))
    d_hd = np.max(np.abs(got["hD"][frames] - want["hD"][frames])) * 1e3
    assert d_ang <= SAME_DEG, f"angles differ by up to {d_ang:.3g} deg"
    assert d_hd <= SAME_DEG, f"h_D differs by up to {d_hd:.3g} mm"


def fine_walk(limb, q_start: np.ndarray, v_start: np.ndarray, v_end: np.ndarray, steps: int = 2000):
    """Independent continuation: plain Newton along the straight input path in many tiny steps; None if it fails."""
    solver = DisplacementSolver(limb)
    q = q_start
    for i in range(1, steps + 1):
        sol = solver.solve(q, v_start + (v_end - v_start) * (i / steps))
        if sol.status != Status.OK:
            return None
        q = sol.q
    return q


def assert_on_the_branch(limb, motion, clean, k: int, inputs: np.ndarray) -> None:
    """Frame k (corrupted) is ok, closed, and is the fine walk's posture with the walk's continuous angles."""
    q = motion.q[k]
    assert motion.status[k] == Status.OK and np.all(np.isfinite(q))
    assert np.max(np.abs(closure_residual(limb, q))) <= TOL
    walked = fine_walk(limb, clean.q[k - 1], inputs[k - 1], inputs[k])
    assert walked is not None
    ang = limb.indices(ANGLES)
    assert np.max(np.abs(np.rad2deg(q[ang] - walked[ang]))) <= SAME_DEG  # not modulo 360: continuous
    assert abs(q[limb.index("hD")] - walked[limb.index("hD")]) * 1e3 <= SAME_DEG


# --------------------------------------------------------------------------------------------
# 1. A corrupted theta11 sample (issue H 1-2)
# --------------------------------------------------------------------------------------------

CORRUPTIONS = {
    "plus_90_deg": lambda x: x + np.pi / 2,  # the awk 'NR==102{$5+=90}' case: flipped the arm before
    "minus_90_deg": lambda x: x - np.pi / 2,
    "zero": lambda x: 0.0,  # wound theta6 and theta9 by 360 deg per frame before
    "plus_180_deg": lambda x: np.pi,
}
HUGE = {"1e6_deg": np.deg2rad(1e6), "1e20_rad": 1e20}


@pytest.mark.parametrize("k", [100, 300, 777])
@pytest.mark.parametrize("kind", sorted(CORRUPTIONS))
def test_corrupted_theta11_sample_stays_on_the_branch(limb, demo_trial, demo_motion, k, kind):
    inputs = demo_trial.inputs.copy()
    inputs[k, 2] = CORRUPTIONS[kind](inputs[k, 2])
    motion = solve_displacement(limb, inputs, demo_trial.t_s)
    others = np.arange(len(inputs)) != k
    assert_same_frames(limb, motion, demo_motion, others)
    # no winding anywhere: every angle in (-180, 180] deg on the other frames, as in the clean trial
    assert np.max(np.abs(np.rad2deg(motion.q[others][:, limb.indices(ANGLES)]))) < 180.0
    assert_on_the_branch(limb, motion, demo_motion, k, inputs)


@pytest.mark.parametrize("kind", sorted(CORRUPTIONS))
def test_corrupted_first_sample_does_not_choose_the_branch(limb, demo_trial, demo_motion, kind):
    """The first frame too is reached from the natural posture by continuation (it used to be Newton from the
    natural posture at the corrupted inputs: +90 deg put all 888 later frames on another branch)."""
    inputs = demo_trial.inputs.copy()
    inputs[0, 2] = CORRUPTIONS[kind](inputs[0, 2])
    motion = solve_displacement(limb, inputs, demo_trial.t_s)
    assert_same_frames(limb, motion, demo_motion, np.arange(len(inputs)) != 0)
    q_home, v_home = natural_home(limb)
    home = DisplacementSolver(limb).solve(q_home, v_home)
    assert home.status == Status.OK
    walked = fine_walk(limb, home.q, v_home, inputs[0])
    assert motion.status[0] == Status.OK and walked is not None
    assert np.max(np.abs(np.rad2deg(motion.q[0] - walked)[limb.indices(ANGLES)])) <= SAME_DEG


@pytest.mark.parametrize("k", [0, 100, 777])
@pytest.mark.parametrize("kind", sorted(HUGE))
def test_huge_theta11_sample_is_flagged_and_leaves_no_trace(limb, demo_trial, demo_motion, k, kind):
    inputs = demo_trial.inputs.copy()
    inputs[k, 2] = HUGE[kind]
    motion = solve_displacement(limb, inputs, demo_trial.t_s)
    assert motion.status[k] == Status.NO_CONVERGENCE  # farther than the continuation follows
    assert np.all(np.isnan(motion.q[k])) and np.isnan(motion.closure_cond[k])
    others = np.arange(len(inputs)) != k
    assert_same_frames(limb, motion, demo_motion, others)
    # the frames after it are exactly those of the trial without that sample
    absent = solve_displacement(limb, np.delete(inputs, k, axis=0))
    np.testing.assert_array_equal(motion.q[others], absent.q)
    np.testing.assert_array_equal(motion.closure_residual[others], absent.closure_residual)
    np.testing.assert_array_equal(motion.closure_cond[others], absent.closure_cond)
    np.testing.assert_array_equal(motion.iterations[others], absent.iterations)


# The wrist 224.5 mm out and theta11 +92.8 deg at frame 310: the branch ends on the way (a fold), the
# fine walk fails there too, and the only nearby closed posture is on another branch.
FOLD_FRAME, FOLD_JUMP = 310, np.array([0.2245, -0.020, np.deg2rad(92.8)])


def test_sample_beyond_the_branch_is_branch_jump_and_leaves_no_trace(limb, demo_trial, demo_motion):
    k = FOLD_FRAME
    inputs = demo_trial.inputs.copy()
    inputs[k] += FOLD_JUMP
    assert fine_walk(limb, demo_motion.q[k - 1], inputs[k - 1], inputs[k]) is None
    motion = solve_displacement(limb, inputs, demo_trial.t_s)
    assert motion.status[k] == Status.BRANCH_JUMP
    assert np.all(np.isnan(motion.q[k])) and np.isnan(motion.closure_residual[k])
    others = np.arange(len(inputs)) != k
    assert_same_frames(limb, motion, demo_motion, others)
    absent = solve_displacement(limb, np.delete(inputs, k, axis=0))
    np.testing.assert_array_equal(motion.q[others], absent.q)


def test_one_newton_solve_over_the_fold_sample_is_flagged_too(limb, demo_trial):
    """Without sub-steps (the whole jump in one Newton solve) the continuity test still refuses the frame."""
    inputs = demo_trial.inputs[FOLD_FRAME - 3 : FOLD_FRAME + 3].copy()
    inputs[3] += FOLD_JUMP
    one_shot = SolverSettings(max_input_step=2 * np.pi, min_input_step=2 * np.pi)
    motion = solve_displacement(limb, inputs, settings=one_shot)
    assert motion.status[3] in FLAGGED and np.all(np.isnan(motion.q[3]))
    assert motion.ok[[0, 1, 2, 4, 5]].all()


def test_plain_newton_from_the_previous_frames_lands_on_another_branch(limb, demo_trial, demo_motion):
    """Why tracking matters, and that the branch check above can fail: Newton from the secant of the two
    previous frames (the old predictor) closes the loops at theta11 + 90 deg, but 180 deg away from the
    posture the fine walk reaches; the tracker reaches the fine walk's posture."""
    k = 100
    v = demo_trial.inputs[k].copy()
    v[2] += np.pi / 2
    walked = fine_walk(limb, demo_motion.q[k - 1], demo_trial.inputs[k - 1], v)
    plain = DisplacementSolver(limb).solve(2 * demo_motion.q[k - 1] - demo_motion.q[k - 2], v)
    assert plain.status == Status.OK and plain.residual <= TOL
    assert np.max(np.abs(wrapped_deg(plain.q - walked))) > 90.0
    inputs = demo_trial.inputs[: k + 2].copy()
    inputs[k] = v
    tracked = solve_displacement(limb, inputs)
    assert np.max(np.abs(wrapped_deg(tracked.q[k] - walked))) <= SAME_DEG


# --------------------------------------------------------------------------------------------
# 2. Isolated frames, continuous angles
# --------------------------------------------------------------------------------------------


def test_frames_after_a_failed_sample_are_identical_to_the_trial_without_it(limb, demo_trial):
    n = 80
    inputs = demo_trial.inputs[:n].copy()
    bad = [10, 11, 40, 60]
    inputs[10, 0] = 2.0  # unreachable
    inputs[11, 2] = np.nan
    inputs[40, 2] = 1e20
    inputs[60, 2] = 1e7
    motion = solve_displacement(limb, inputs)
    assert [motion.status[k] for k in bad] == [Status.UNREACHABLE, Status.NO_CONVERGENCE] + [Status.NO_CONVERGENCE] * 2
    keep = np.setdiff1d(np.arange(n), bad)
    absent = solve_displacement(limb, inputs[keep])
    np.testing.assert_array_equal(motion.q[keep], absent.q)
    np.testing.assert_array_equal(motion.iterations[keep], absent.iterations)
    assert np.all(np.isnan(motion.q[bad]))


def test_a_long_gap_is_walked_in_substeps_on_the_branch(limb, demo_trial, demo_motion):
    """300 unreachable frames (3 s, theta11 moves by tens of degrees): the frame after the gap is the clean one."""
    inputs = demo_trial.inputs.copy()
    inputs[200:500, 0] = 2.0
    motion = solve_displacement(limb, inputs)
    assert set(motion.status[200:500]) == {Status.UNREACHABLE}
    outside = np.ones(len(inputs), bool)
    outside[200:500] = False
    assert_same_frames(limb, motion, demo_motion, outside)


def test_angles_are_continuous_over_full_turns_of_theta11(limb, demo_motion):
    """theta11 driven through two full turns in 1 deg steps: no free angle jumps by 360 deg; each is within
    180 deg of the previous frame, and the posture repeats after each full turn."""
    q = demo_motion.q[0]
    v0 = q[limb.indices(("r1x", "r1y", "theta11"))]
    turn = 360
    values = np.tile(v0, (2 * turn + 1, 1))
    values[:, 2] = v0[2] + np.deg2rad(np.arange(2 * turn + 1))
    motion = solve_displacement(limb, values, q0=q)
    assert motion.ok.all()  # the anatomical branch goes all the way round at this wrist position
    free = limb.indices(FREE_ANGLES)
    assert np.max(np.abs(np.diff(motion.q[:, free], axis=0))) < np.deg2rad(180.0)
    np.testing.assert_allclose(wrapped_deg(motion.q[turn] - motion.q[0])[free], 0, atol=1e-6)


# --------------------------------------------------------------------------------------------
# 3. Random smooth paths with random single-sample spikes
# --------------------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    start=st.integers(0, 840),
    amp_mm=st.floats(-20, 20),
    amp_deg=st.floats(-20, 20),
    freq_hz=st.floats(0.1, 1.0),
    phase=st.floats(0, 2 * np.pi),
    j=st.integers(1, 38),
    spike=st.sampled_from(["theta11", "wrist", "zero", "huge"]),
    size=st.floats(0.2, 1.0),
    sign=st.sampled_from([-1.0, 1.0]),
)
# theta11 - 180 deg: theta9 moves by 181 deg there and back; re-wrapping to within 180 deg of the previous
# frame used to report every later frame's theta9 360 deg off the clean trial's
@example(start=7, amp_mm=0.0, amp_deg=20.0, freq_hz=1.0, phase=2.0, j=34, spike="theta11", size=1.0, sign=-1.0)
def test_spikes_never_move_the_other_frames_to_another_branch(
    limb, demo_trial, start, amp_mm, amp_deg, freq_hz, phase, j, spike, size, sign
):
    n = 40
    t = demo_trial.t_s[start : start + n]
    wave = np.sin(2 * np.pi * freq_hz * t + phase)
    smooth = demo_trial.inputs[start : start + n].copy()
    smooth[:, 0] += amp_mm * 1e-3 * wave
    smooth[:, 2] += np.deg2rad(amp_deg) * wave
    clean = solve_displacement(limb, smooth, t)
    assume(clean.ok.all())
    spiked = smooth.copy()
    if spike == "theta11":
        spiked[j, 2] += sign * size * np.pi  # 36 to 180 deg
    elif spike == "wrist":
        spiked[j, int(size * 10) % 2] += sign * size * 0.2  # 40 to 200 mm
    elif spike == "zero":
        spiked[j, 2] = 0.0
    else:
        spiked[j, 2] = sign * 1e6 * size
    motion = solve_displacement(limb, spiked, t)
    assert_same_frames(limb, motion, clean, np.arange(n) != j)
    if motion.status[j] == Status.OK:
        assert_on_the_branch(limb, motion, clean, j, spiked)
    else:
        assert np.all(np.isnan(motion.q[j])) and np.isnan(motion.closure_cond[j])


# --------------------------------------------------------------------------------------------
# 4. Through the command line: the awk 'NR==102{$5+=90}' trial
# --------------------------------------------------------------------------------------------


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(encoding="utf-8", newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [dict(zip(rows[0], r, strict=True)) for r in rows[1:]]


def test_cli_corrupted_row_keeps_every_other_frame(tmp_path, capsys):
    header, rows = read_csv(DEMO_TRIAL)
    k = 100  # file line 102: the header is line 1
    rows[k]["theta11_deg"] = repr(float(rows[k]["theta11_deg"]) + 90.0)
    corrupted = tmp_path / "g.csv"
    with corrupted.open("w", encoding="utf-8", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        w.writerows([r[c] for c in header] for r in rows)
    codes = [main(["analyze", str(DEMO_TRIAL), "--out", str(tmp_path / "clean")])]
    # the spike test would flag the row (input_spike, tests/test_signal.py): off, to test the continuation
    codes.append(main(["analyze", str(corrupted), "--out", str(tmp_path / "bad"), "--spikes", "off"]))
    capsys.readouterr()
    assert codes[0] == codes[1] != 2

    head, got = read_csv(tmp_path / "bad" / "displacement.csv")
    _, ref = read_csv(REFERENCE_DIR / "displacement.csv")
    assert head[-1] == "closure_cond" and head[head.index("closure_residual") + 1] == "status"
    assert [r["status"] for r in got] == ["ok"] * len(rows)
    coords = [f"{a}_deg" for a in ANGLES] + ["hD_mm"]
    for i, (g, r) in enumerate(zip(got, ref, strict=True)):
        cond = float(g["closure_cond"])
        assert np.isfinite(cond) and cond >= 1.0
        if i == k:
            assert abs(float(g["theta11_deg"]) - float(r["theta11_deg"]) - 90.0) < 1e-9
            continue
        for c in coords:
            assert abs(float(g[c]) - float(r[c])) <= SAME_DEG, (i, c)
    # the forces follow: F32 on every other frame as in the clean run (it was off by up to 318 N)
    name = "forces_three_actuator.csv"
    _, f_bad = read_csv(tmp_path / "bad" / name)
    _, f_clean = read_csv(tmp_path / "clean" / name)
    for i, (g, c) in enumerate(zip(f_bad, f_clean, strict=True)):
        if i == k or c["status"] != "ok":
            continue
        for col in ("F32x_N", "F32y_N", "F32z_N"):
            a, b = float(g[col]), float(c[col])
            assert abs(a - b) <= 1e-6 * max(1.0, abs(b)), (i, col, a, b)


def test_translations_and_angles_use_one_characteristic_length(limb):
    """The unit-free scales: rad for angles, q / L for lengths, L = |r_AB| + |r_BE|."""
    solver = DisplacementSolver(limb)
    p = limb.params
    assert solver.length_m == pytest.approx(np.linalg.norm(p.r3_AB) + np.linalg.norm(p.r7_BE))
    for name in ("hD", "r1x", "r1y"):
        assert name in TRANSLATIONS and solver.q_scale[limb.index(name)] == 1.0 / solver.length_m
    for name in ANGLES:
        assert solver.q_scale[limb.index(name)] == 1.0
