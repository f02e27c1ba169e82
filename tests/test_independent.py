"""``limbmodel analyze --subject`` against an independent implementation (tests/independent.py).

For subjects with another mass and other bone scales, on trials made here that the package has
never seen, the three result files agree with the independent numpy/scipy implementation within
1e-6 deg, mm, N and N·m (three-actuator frames the package flags singular are skipped). The
trials follow the demo trial's recipe (docs/guide/trials.md): the demo's θ11 and load, and a wrist path that
the subject can reach, made by the forward kinematics of a smooth joint path (θ7 and θ12 held to
a smooth curve, the closure solved for the rest). The paper's subject is checked against the
shipped reference first, as a check of the checker.
"""

from __future__ import annotations

from pathlib import Path

import independent as ind
import numpy as np
import pytest

from limbmodel.cli import main
from limbmodel.names import COORDINATES

pytestmark = pytest.mark.slow

TOL = 1e-6  # deg, mm, N, N·m
HD_MAX_M = 10e-3  # the anatomical branch keeps h_D within some mm (paper subject: -3.3 to 4.0 mm)
ANGLES = tuple(f"theta{i}" for i in range(1, 13))
WRENCH = ind.wrench_columns()
LOAD = ("Fdx_N", "Fdy_N", "Fdz_N", "Tdx_Nm", "Tdy_Nm", "Tdz_Nm")
DATA = Path(__file__).resolve().parents[1] / "limbmodel" / "data"

SUBJECTS = {
    # the example of docs/guide/subjects.md: a lighter subject, shorter humerus but an explicit r3_AB, longer forearm
    "light": """\
mass_kg = 62.0
upper_arm_mass_fraction = 0.028
forearm_mass_fraction = 0.016
radius_mass_share = 0.5
upper_arm_scale = 0.95
forearm_scale = 1.04
gravity_m_s2 = 9.81
[points_mm]
r3_AB = [23.85, 25.19, -297.21]
""",
    # a heavier subject, longer humerus, shorter forearm, unequal forearm bones, another gravity
    "heavy": """\
mass_kg = 91.5
upper_arm_mass_fraction = 0.031
forearm_mass_fraction = 0.018
radius_mass_share = 0.58
upper_arm_scale = 1.07
forearm_scale = 0.96
gravity_m_s2 = 9.78
""",
}
# trial recipe per subject: (every n-th demo frame, theta12 held (deg), theta7 mean and swing (deg), r1z (mm))
RECIPES = {"light": (4, 91.0, -95.0, 3.0, 0.0), "heavy": (3, 87.0, -93.0, 5.0, 12.5)}


def read_csv(path: Path) -> np.ndarray:
    return np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")


def make_trial(params, path: Path, every: int, theta12_deg: float, theta7_deg: float, swing_deg: float, r1z_mm: float):
    """Write a reachable trial for ``params``; return the joint path it was made from (rad)."""
    demo = read_csv(DATA / "paper_like_trial.csv")[::every]
    t = demo["t_s"]
    theta11 = np.deg2rad(demo["theta11_deg"])
    theta7 = np.deg2rad(theta7_deg - swing_deg * (1.0 - np.cos(2 * np.pi * t / 8.88)))
    theta12 = np.deg2rad(theta12_deg)
    free = (
        "theta1",
        "theta2",
        "theta3",
        "theta4",
        "theta5",
        "theta6",
        "theta8",
        "theta9",
        "theta10",
        "hD",
        "r1x",
        "r1y",
    )
    nat = dict(zip(ind.UNKNOWNS, ind.natural_posture(theta11[0]), strict=True))
    x = np.array([nat.get(n, 0.0) for n in free])
    x[-2:] = 0.1, -0.3  # r1x, r1y: any start; the closure puts the wrist where the limb takes it
    rows = []
    for k in range(len(t)):
        fixed = {"theta7": theta7[k], "theta11": theta11[k], "theta12": theta12}
        x, res = ind.solve_closure(params, fixed, free, x, r1z_mm * 1e-3)
        assert res < 1e-12, f"frame {k}: the generating path does not close ({res:.1e})"
        assert abs(x[free.index("hD")]) < HD_MAX_M, f"frame {k}: the generating path left the anatomical branch"
        rows.append([x[-2] * 1e3, x[-1] * 1e3])
    r1 = np.array(rows)
    header = "t_s,r1x_mm,r1y_mm,r1z_mm,theta11_deg," + ",".join(LOAD)
    table = np.column_stack([t, r1, np.full(len(t), r1z_mm), demo["theta11_deg"], *(demo[c] for c in LOAD)])
    np.savetxt(path, table, delimiter=",", header=header, comments="", fmt="%.12f")
    return {"theta7": theta7, "theta12": np.full(len(t), theta12)}


def independent_results(params, trial: np.ndarray, actuators=("theta1", "theta2", "theta3")):
    """The independent displacement (deg, mm), three- and multi-actuator results of a trial table."""
    inputs = np.column_stack([trial["r1x_mm"] * 1e-3, trial["r1y_mm"] * 1e-3, np.deg2rad(trial["theta11_deg"])])
    r1z = float(trial["r1z_mm"][0]) * 1e-3 if "r1z_mm" in trial.dtype.names else 0.0
    q = ind.displacement(params, inputs, r1z)
    load = np.column_stack([trial[c] for c in LOAD])
    three, tau, objective, multi = [], [], [], []
    for k in range(len(q)):
        qk = dict(zip(COORDINATES, q[k], strict=True))
        x, t, _ = ind.three_actuator(params, qk, load[k, :3], load[k, 3:], actuators)
        xm, j = ind.multi_actuator(params, qk, load[k, :3], load[k, 3:])
        three.append(x), tau.append(t), multi.append(xm), objective.append(j)
    disp = {c: np.rad2deg(q[:, COORDINATES.index(c)]) for c in ANGLES}
    disp["hD"] = q[:, COORDINATES.index("hD")] * 1e3
    return disp, np.array(three), np.array(tau), np.array(multi), np.array(objective)


def assert_close(actual, expected, what: str, tol: float = TOL) -> None:
    err = np.abs(np.asarray(actual, float) - np.asarray(expected, float))
    worst = int(np.argmax(err))
    assert err[worst] < tol, f"{what}: off by {err[worst]:.3e} at row {worst}"


def test_independent_matches_the_reference_on_the_paper_subject(reference):
    """The checker itself: on the demo trial it reproduces the shipped reference (the paper's subject)."""
    trial = read_csv(DATA / "paper_like_trial.csv")
    disp, three, _, multi, _ = independent_results(ind.subject_from_toml(""), trial)
    ref = reference
    for c in ANGLES:
        assert_close(disp[c], ref["displacement"][f"{c}_deg"], c)
    assert_close(disp["hD"], ref["displacement"]["hD_mm"], "hD")
    ok = np.isfinite(ref["forces_three_actuator"]["F12x_N"])
    assert ok.sum() > 0.95 * len(ok)
    for i, c in enumerate(WRENCH):
        assert_close(three[ok, i], ref["forces_three_actuator"][c][ok], f"three {c}")
    for i, c in enumerate(WRENCH[:24]):
        assert_close(multi[:, i], ref["forces_multi_actuator"][c], f"multi {c}")


@pytest.mark.parametrize("name", sorted(SUBJECTS))
def test_analyze_subject_agrees_with_the_independent_implementation(tmp_path, name):
    subject = tmp_path / f"{name}.toml"
    subject.write_text(SUBJECTS[name])
    params = ind.subject_from_toml(SUBJECTS[name])
    trial_path = tmp_path / "trial.csv"
    path = make_trial(params, trial_path, *RECIPES[name])
    out = tmp_path / "out"
    rc = main(["analyze", str(trial_path), "--subject", str(subject), "--out", str(out), "--quiet"])
    d = read_csv(out / "displacement.csv")
    f3 = read_csv(out / "forces_three_actuator.csv")
    fm = read_csv(out / "forces_multi_actuator.csv")
    assert rc == (1 if (f3["status"] != "ok").any() else 0)

    trial = read_csv(trial_path)
    disp, three, tau, multi, objective = independent_results(params, trial)
    assert (d["status"] == "ok").all()
    for c in ANGLES:
        assert_close(d[f"{c}_deg"], disp[c], f"displacement {c}")
    assert_close(d["hD_mm"], disp["hD"], "displacement hD")
    # the package found the very joint path the trial was made from (same branch)
    assert_close(d["theta7_deg"], np.rad2deg(path["theta7"]), "theta7 against the generating path")
    assert_close(d["theta12_deg"], np.rad2deg(path["theta12"]), "theta12 against the generating path")

    ok = f3["status"] == "ok"
    assert ok.sum() > 0.9 * len(ok), "too few regular three-actuator frames for the test to mean much"
    assert set(f3["status"][~ok]) <= {"singular"}
    for i, c in enumerate(WRENCH):
        assert_close(f3[c][ok], three[ok, i], f"three-actuator {c}")
    for i, a in enumerate(("theta1", "theta2", "theta3")):
        assert_close(f3[f"tau_{a}_Nm"][ok], tau[ok, i], f"three-actuator tau_{a}")

    assert (fm["status"] == "ok").all()
    for i, c in enumerate(WRENCH[:24]):
        assert_close(fm[c], multi[:, i], f"multi-actuator {c}")
    assert_close(fm["objective"], objective, "multi-actuator objective")


def test_other_actuators_agree_including_a_prismatic_one(tmp_path):
    """Actuators theta4, theta7, r1x: the efforts' signs (revolute and prismatic) match the independent ones.

    These actuators leave frames with cond in the thousands and forces of some 100 N, which magnify
    the ~1e-11 rad difference between the two displacement solutions by the frame's conditioning:
    1e-6 plus 1e-10 · cond · the frame's largest force (observed: at most 1e-11 · cond · force).
    """
    actuators = ("theta4", "theta7", "r1x")
    subject = tmp_path / "light.toml"
    subject.write_text(SUBJECTS["light"])
    params = ind.subject_from_toml(SUBJECTS["light"])
    trial_path = tmp_path / "trial.csv"
    make_trial(params, trial_path, 8, *RECIPES["light"][1:])
    out = tmp_path / "out"
    argv = ["analyze", str(trial_path), "--subject", str(subject), "--out", str(out), "--quiet"]
    main([*argv, "--actuators", ",".join(actuators)])
    f3 = read_csv(out / "forces_three_actuator.csv")
    _, three, tau, _, _ = independent_results(params, read_csv(trial_path), actuators)
    ok = f3["status"] == "ok"
    assert ok.sum() > 0.9 * len(ok)
    scale = np.max(np.abs(three[ok]), axis=1)
    package = np.column_stack(
        [f3[c][ok] for c in WRENCH] + [f3[f"tau_{a}_{'N' if a == 'r1x' else 'Nm'}"][ok] for a in actuators]
    )
    expected = np.column_stack([three[ok], tau[ok]])
    err = np.abs(package - expected)
    bound = TOL + 1e-10 * (f3["cond"][ok] * scale)[:, None]
    assert (err <= bound).all(), f"worst {err.max():.3e} (force scale {scale.max():.0f} N)"
    assert np.abs(tau[ok]).max() > 1.0  # the efforts are not all zero: their sign is tested
