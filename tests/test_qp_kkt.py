"""The bounded load-sharing QP is solved exactly, and ``ok`` means KKT holds and every number is finite.

Issue 15 §3: with T32x in ±0.05 N·m and T42z in ±0.1 N·m, ProxSuite stopped up to 3e-5 above the optimum
and said ``ok``. Here every frame is compared with an independent exact solution: the enumeration of the
active sets of the 6-variable QP (exact for box bounds on x = x0 + N y: the optimum is the equality-
constrained minimum of its own active set, and every other feasible candidate is no lower), cross-checked
with SciPy's SLSQP. Issue 20 #2, #3: bad bounds and weights are bad input, and no ``ok`` row carries a
non-finite number.
"""

from __future__ import annotations

import csv
import itertools
import math
from pathlib import Path

import numpy as np
import physics as ph
import pytest
import scipy.optimize

from limbmodel.cli import main
from limbmodel.errors import InvalidParameterError
from limbmodel.io.demo import demo_trial_path
from limbmodel.physics import sharing
from limbmodel.physics.kinematics import solve_displacement
from limbmodel.physics.results import flag_non_finite
from limbmodel.physics.sharing import (
    VARIABLES,
    LoadSharingSolver,
    SharingProblemBuilder,
    SharingWeights,
    bound_mapping,
    bounds_arrays,
    multi_actuator,
)
from limbmodel.pipeline import check_options
from limbmodel.status import Status

ISSUE_BOUNDS = {"T32x_Nm": (-0.05, 0.05), "T42z_Nm": (-0.1, 0.1)}  # issue 15's case
TIGHT_BOUNDS = {"T32x_Nm": (-0.01, 0.01), "T42z_Nm": (-0.02, 0.02), "T43x_Nm": (-0.1, 0.1)}  # active on every frame
KKT = 1e-9


def exact_optimum(problem, k: int) -> tuple[np.ndarray, float, int] | None:
    """(x (24,), J, number of active bounds) of frame k by enumerating every active set; None if infeasible."""
    x0, N, h = problem.x0[k], problem.N[k], problem.hessian_diagonal
    rows = np.flatnonzero(np.isfinite(problem.lower) | np.isfinite(problem.upper))
    A, g = N.T @ (h[:, None] * N), N.T @ (h * x0)
    tol = 1e-12 * max(1.0, np.abs(x0).max())
    best = None
    for sides in itertools.product((0, -1, 1), repeat=len(rows)):
        active = [r for r, s in zip(rows, sides, strict=True) if s]
        value = [problem.lower[r] if s < 0 else problem.upper[r] for r, s in zip(rows, sides, strict=True) if s]
        m = len(active)
        kkt = np.block([[A, N[active].T], [N[active], np.zeros((m, m))]])
        try:
            y = np.linalg.solve(kkt, np.concatenate([-g, np.array(value) - x0[active]]))[:6]
        except np.linalg.LinAlgError:
            continue
        x = x0 + N @ y
        if np.all(x[rows] >= problem.lower[rows] - tol) and np.all(x[rows] <= problem.upper[rows] + tol):
            J = 0.5 * float(np.sum(h * x * x))
            if best is None or best[1] > J:
                best = (x, J, m)
    return best


def x_matrix(result) -> np.ndarray:
    """(N, 24) QP vectors of a result, in VARIABLES order."""
    w = result.wrenches
    return np.column_stack([np.concatenate([w.force_N[j], w.torque_Nm[j]], axis=1) for j in ("12", "32", "42", "43")])


@pytest.fixture(scope="module")
def generated(limb, demo_trial):
    """A generated trial of 601 frames (the issue's length): the demo's inputs resampled, another load."""
    t = np.linspace(demo_trial.t_s[0], demo_trial.t_s[-1], 601)
    inputs = np.column_stack([np.interp(t, demo_trial.t_s, demo_trial.inputs[:, i]) for i in range(3)])
    Fd = np.column_stack([np.interp(t, demo_trial.t_s, demo_trial.Fd_N[:, i]) for i in range(3)])
    Fd[:, 0] += 3.0 * np.sin(2 * np.pi * t / t[-1])
    Td7 = np.column_stack([np.interp(t, demo_trial.t_s, demo_trial.Td7_Nm[:, i]) for i in range(3)])
    Td7[:, 2] += 0.05 * np.cos(3 * np.pi * t / t[-1])
    return solve_displacement(limb, inputs, t), Fd, Td7


@pytest.mark.parametrize(
    ("case", "bounds"), [("demo", ISSUE_BOUNDS), ("generated", ISSUE_BOUNDS), ("demo", TIGHT_BOUNDS)]
)
def test_bounded_qp_is_the_exact_optimum(limb, demo_motion, demo_trial, generated, case, bounds):
    """Objective and variables equal the enumerated optimum to 1e-9 on every frame, and every frame is ok."""
    motion, Fd, Td7 = (demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm) if case == "demo" else generated
    assert motion.ok.all()
    result = multi_actuator(limb, motion, Fd, Td7, bounds=bounds)
    problem = SharingProblemBuilder(limb, bounds=bounds).build_frames(motion.q, Fd, Td7)
    x = x_matrix(result)
    active = 0
    for k in range(len(motion)):
        found = exact_optimum(problem, k)
        assert found is not None, k
        x_exact, J_exact, n_active = found
        active += n_active > 0
        assert result.status[k] == "ok", k
        assert abs(result.objective[k] - J_exact) <= KKT * max(1.0, J_exact), (k, result.objective[k] - J_exact)
        assert np.abs(x[k] - x_exact).max() <= KKT * max(1.0, np.abs(problem.x0[k]).max()), k
    assert np.all(result.primal_residual <= KKT) and np.all(result.dual_residual <= KKT)
    if bounds is TIGHT_BOUNDS:
        assert active >= 0.95 * len(motion)  # bounds active on (almost) every frame
    else:
        assert active >= 50  # the issue's bounds bind on part of the trial


def test_enumeration_agrees_with_slsqp(limb, demo_motion, demo_trial):
    """The reference itself, checked against SciPy's SLSQP (tight tolerance) on frames across the trial."""
    problem = SharingProblemBuilder(limb, bounds=TIGHT_BOUNDS).build_frames(
        demo_motion.q, demo_trial.Fd_N, demo_trial.Td7_Nm
    )
    h, rows = problem.hessian_diagonal, [VARIABLES.index(v) for v in TIGHT_BOUNDS]
    for k in range(0, len(problem), 97):
        x0, N = problem.x0[k], problem.N[k]

        def objective(y, x0=x0, N=N):
            x = x0 + N @ y
            return 0.5 * np.sum(h * x * x), N.T @ (h * x)

        def slack(y, x0=x0, N=N):  # >= 0: both sides of each bound
            x = (x0 + N @ y)[rows]
            return np.concatenate([x - problem.lower[rows], problem.upper[rows] - x])

        cons = [{"type": "ineq", "fun": slack, "jac": lambda y, N=N: np.vstack([N[rows], -N[rows]])}]
        sol = scipy.optimize.minimize(
            objective, np.zeros(6), jac=True, constraints=cons, method="SLSQP", options={"ftol": 1e-15, "maxiter": 500}
        )
        _, J_exact, _ = exact_optimum(problem, k)
        assert abs(sol.fun - J_exact) <= 1e-8 * J_exact, k


def test_residuals_are_the_final_points_and_ok_needs_kkt(limb, demo_motion, demo_trial, monkeypatch):
    """primal/dual residuals are recomputed from x and ν; a point off the optimum is not ok, whatever its solver."""
    rows = list(range(0, len(demo_motion), 50))
    problem = SharingProblemBuilder(limb, bounds=TIGHT_BOUNDS).build_frames(
        demo_motion.q[rows], demo_trial.Fd_N[rows], demo_trial.Td7_Nm[rows]
    )
    sol = LoadSharingSolver().solve(problem)
    assert np.all(sol.status == Status.OK)
    violation = np.maximum(np.maximum(problem.lower - sol.x, sol.x - problem.upper), 0.0).max(axis=1)
    assert np.array_equal(sol.primal_residual, violation)
    h, nu = problem.hessian_diagonal, sol.bound_multipliers
    stationarity = np.abs(np.einsum("kij,ki->kj", problem.N, h * sol.x + nu)).max(axis=1)
    assert np.all(sol.dual_residual >= stationarity) and np.all(sol.dual_residual <= KKT)
    upper = nu > 0  # multipliers' signs: ν > 0 only at an upper bound, ν < 0 only at a lower one
    assert np.all(np.abs(sol.x - problem.upper)[upper] <= 1e-12)
    assert np.all(np.abs(sol.x - problem.lower)[nu < 0] <= 1e-12)

    def off_optimum(A, g, C, lo, hi, y, z):  # feasible (interior-ward) but not optimal: stationarity fails
        return 0.999 * y, z, 0

    monkeypatch.setattr(sharing, "_active_set", off_optimum)
    bad = LoadSharingSolver().solve(problem)
    assert set(bad.status) == {Status.MAX_ITERATIONS}
    assert np.all(bad.dual_residual > KKT) and np.all(np.isnan(bad.objective))


def test_equality_bound_on_a_movable_variable_is_met_exactly(limb, demo_motion, demo_trial):
    """lo = hi on a variable that y moves is feasible (an equality), not infeasible: it holds exactly."""
    rows = list(range(0, 200, 10))
    motion = ph.sub_motion(demo_motion, rows)
    bounds = {"T32x_Nm": (0.1, 0.1), "T42z_Nm": (-0.1, 0.1)}
    r = multi_actuator(limb, motion, demo_trial.Fd_N[rows], demo_trial.Td7_Nm[rows], bounds=bounds)
    assert np.all(r.status == "ok")
    assert np.abs(r.wrenches.torque_Nm["32"][:, 0] - 0.1).max() <= 1e-12


# --- bounds and weights: bad input, in one check shared by the API and the command line -----------------

BAD_RANGES = [
    (math.inf, math.inf),
    (-math.inf, -math.inf),
    (math.nan, 1.0),
    (-1.0, math.nan),
    (2.0, 1.0),
    (1e300, 1e300),
    (-1e13, 0.0),
    (math.inf, 1.0),
]


@pytest.mark.parametrize("rng", BAD_RANGES)
def test_bad_bound_is_refused_by_the_api(limb, demo_motion, demo_trial, rng):
    with pytest.raises(InvalidParameterError, match="NAME=LOW:HIGH"):
        check_options(("theta1", "theta2", "theta3"), (1.0,), {"T32x_Nm": rng})
    with pytest.raises(InvalidParameterError, match="T32x_Nm"):
        multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, bounds={"T32x_Nm": rng})


def test_good_bounds_pass(limb):
    lower, upper = bounds_arrays({"T32x_Nm": (-math.inf, math.inf), "T42z_Nm": (-1e12, 0.0), "F43x_N": (5.0, 5.0)})
    assert lower[VARIABLES.index("F43x_N")] == upper[VARIABLES.index("F43x_N")] == 5.0
    assert bound_mapping([("T32x_Nm", (-1.0, 1.0))]) == {"T32x_Nm": (-1.0, 1.0)}
    assert bound_mapping([]) is None


def test_repeated_bound_is_refused():
    with pytest.raises(InvalidParameterError, match="T32x_Nm is bounded twice"):
        bound_mapping([("T32x_Nm", (-1.0, 1.0)), ("T42z_Nm", (-1.0, 1.0)), ("T32x_Nm", (-2.0, 2.0))])


def run_cli(capsys, *args: str) -> tuple[int, str]:
    code = main(["analyze", "no-such-trial.csv", "--out", "never-written", *args])  # options are checked first
    return code, capsys.readouterr().err


@pytest.mark.parametrize(
    "text", ["T32x_Nm=inf:inf", "T32x_Nm=-inf:-inf", "T32x_Nm=nan:1", "T32x_Nm=2:1", "T32x_Nm=1e300:1e300"]
)
def test_bad_bound_is_exit_2_with_one_line(capsys, text):
    code, err = run_cli(capsys, "--bound", text)
    assert code == 2
    assert err.count("\n") == 1 and "NAME=LOW:HIGH" in err and "T32x_Nm" in err and "Traceback" not in err


def test_repeated_bound_on_the_command_line_names_the_variable(capsys):
    code, err = run_cli(capsys, "--bound", "T32x_Nm=-1:1", "--bound", "T42z_Nm=-1:1", "--bound", "T32x_Nm=-2:2")
    assert code == 2 and "T32x_Nm is bounded twice" in err


@pytest.mark.parametrize("name", ["w2", "w3", "w4", "w5"])
@pytest.mark.parametrize("value", [1e308, 1e-310])
def test_torque_weights_have_a_range(name, value):
    with pytest.raises(InvalidParameterError, match=f"{name} = .*between 1e-300 and 1e\\+290"):
        SharingWeights(**{name: value})
    SharingWeights(**{name: 1e290})
    SharingWeights(**{name: 1e-300})


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--weights", "1,1e308,1,1,1"), "keep w2…w5 between 1e-300 and 1e+290"),
        (("--weights", "-1,1,1,1,1"), "weight w1 must be a finite number > 0"),
        (("--weights=-1,1,1,1,1",), "weight w1 must be a finite number > 0"),
        (("--weights", "1,-1,1,1,1"), "weight w2 must be a finite number > 0"),
        (("--load-scale", "-1,2"), "load scale must be a finite number >= 0"),
        (("--s1", "-inf"), "s1 must be a finite number > 0"),
    ],
)
def test_weights_and_negative_values_get_our_message(capsys, args, message):
    code, err = run_cli(capsys, *args)
    assert code == 2 and message in err and "expected one argument" not in err
    assert err.count("\n") == 1


# --- issue 20 #3: every number of an ok row is finite ------------------------------------------------


def short_trial(tmp_path: Path, demo_trial_path: Path, big_fdx_row: int | None = None) -> Path:
    rows = list(csv.reader(demo_trial_path.open()))[:11]
    if big_fdx_row is not None:
        rows[1 + big_fdx_row][rows[0].index("Fdx_N")] = "1e200"
    path = tmp_path / "t.csv"
    with path.open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    return path


@pytest.mark.parametrize(("key", "value"), [("mass_kg", "1e200"), ("gravity_m_s2", "1e300")])
def test_an_absurd_subject_is_bad_input_before_any_number(tmp_path, capsys, key, value):
    """A subject file's mass or gravity far beyond its valid range is refused (exit 2, naming the key): it
    cannot reach the analyses and overflow there."""
    trial = short_trial(tmp_path, demo_trial_path())
    subject = tmp_path / "s.toml"
    subject.write_text(f"{key} = {value}\n")
    out = tmp_path / "out"
    assert main(["analyze", str(trial), "--out", str(out), "--subject", str(subject)]) == 2
    err = capsys.readouterr().err
    assert f"key '{key}'" in err and "valid range" in err
    assert not out.exists()


@pytest.mark.parametrize("scale", [1e200, 1e300])
def test_a_subject_given_in_python_that_overflows_gives_non_finite_rows(scale):
    """The same absurd numbers through the API (no subject file to refuse them): no row is 'ok' with inf."""
    import dataclasses

    from limbmodel import analyze, read_trial
    from limbmodel.model.params import PAPER

    trial = read_trial(demo_trial_path())
    params = dataclasses.replace(PAPER, gravity_m_s2=scale)
    result = analyze(trial, params=params, load_scales=(1.0,))
    for r in (*result.three.values(), *result.multi.values()):
        ok = r.status == "ok"
        for joint in r.wrenches.joints:
            assert np.isfinite(r.wrenches.force_N[joint][ok]).all()
            assert np.isfinite(r.wrenches.torque_Nm[joint][ok]).all()
    multi = result.multi[1.0]
    assert np.isfinite(multi.objective[multi.status == "ok"]).all()
    assert (multi.status == "non_finite").any()


@pytest.mark.parametrize("case", ["Fdx_N", "load_scale"])
def test_no_ok_row_carries_a_non_finite_number(tmp_path, capsys, case):
    trial = short_trial(tmp_path, demo_trial_path(), 3 if case == "Fdx_N" else None)
    extra: list[str] = []
    if case == "load_scale":
        extra = ["--load-scale", "1e300"]
    out = tmp_path / "out"
    code = main(["analyze", str(trial), "--out", str(out), "--quiet", *extra])
    assert code == 1  # frames failed, reported as such
    multi = next(out.glob("forces_multi_actuator*.csv"))
    statuses = {}
    for path in out.glob("*.csv"):
        for row in csv.DictReader(path.open()):
            statuses.setdefault(path.name, []).append(row["status"])
            if row["status"] == "ok":
                numbers = [float(v) for k, v in row.items() if k != "status" and v not in ("true", "false")]
                assert all(math.isfinite(v) for v in numbers), (path.name, row)
    expected = ["ok"] * 3 + ["non_finite"] + ["ok"] * 6 if case == "Fdx_N" else ["non_finite"] * 10
    assert statuses[multi.name] == expected


def test_flag_non_finite_is_the_one_rule():
    status = np.array([Status.OK, Status.OK, Status.SINGULAR, Status.OK], dtype=object)
    flagged = flag_non_finite(status, np.array([1.0, np.inf, np.nan, 2.0]), np.array([[1.0, 2.0]] * 3 + [[np.nan, 1]]))
    assert flagged.tolist() == [False, True, False, True]
    assert status.tolist() == [Status.OK, Status.NON_FINITE, Status.SINGULAR, Status.NON_FINITE]


@pytest.mark.parametrize("rng", [(1.0, 2.0, 3.0), "ab", (10**400, 1.0), None])
def test_malformed_bound_value_is_bad_input(rng):
    with pytest.raises(InvalidParameterError, match="T32x_Nm"):
        bounds_arrays({"T32x_Nm": rng})


@pytest.mark.parametrize("bounds", [None, ISSUE_BOUNDS])
def test_weights_decades_apart_give_statuses_not_a_crash(limb, demo_motion, demo_trial, bounds):
    """w4 = 1e-300 beside w5 = 1e290: some frames' normal matrix is singular to working precision."""
    rows = list(range(0, len(demo_motion), 40))
    motion = ph.sub_motion(demo_motion, rows)
    weights = SharingWeights(w4=1e-300, w5=1e290)
    r = multi_actuator(limb, motion, demo_trial.Fd_N[rows], demo_trial.Td7_Nm[rows], weights=weights, bounds=bounds)
    assert Status.NON_FINITE in set(r.status)
    ok = r.status == "ok"
    assert np.isfinite(x_matrix(r)[ok]).all() and np.isfinite(r.objective[ok]).all()
    assert np.isnan(x_matrix(r)[~ok]).all()


def test_bounds_that_are_not_a_mapping_are_bad_input(limb, demo_motion, demo_trial):
    with pytest.raises(InvalidParameterError, match="mapping"):
        multi_actuator(limb, demo_motion, demo_trial.Fd_N, demo_trial.Td7_Nm, bounds=[("T32x_Nm", (-1.0, 1.0))])


def random_problem(rng: np.random.Generator, n: int = 4, bounded: int | None = None):
    """A synthetic bounded QP of the solver's shape: F12 fixed, F43/T43 = y, ``bounded`` (default 1–4) bounds
    of every kind."""
    N = rng.normal(size=(n, 24, 6))
    N[:, 18:], N[:, :3] = np.eye(6), 0.0
    x0 = rng.normal(size=(n, 24)) * rng.choice([1.0, 10.0, 100.0])
    x0[:, 18:] = 0.0
    lower, upper = np.full(24, -np.inf), np.full(24, np.inf)
    for i in rng.choice(np.arange(3, 24), size=bounded or rng.integers(1, 5), replace=False):
        c, w, kind = 2.0 * rng.normal(), abs(rng.normal()) * rng.choice([0.0, 0.1, 1.0, 5.0]), rng.integers(4)
        if kind == 0:
            lower[i], upper[i] = c - w, c + w
        elif kind == 1:
            lower[i] = c  # one-sided: ProxSuite may leave a stray multiplier on the infinite side
        elif kind == 2:
            upper[i] = c
        else:
            lower[i] = upper[i] = c
    return sharing.SharingProblem(x0, N, SharingWeights().hessian_diagonal(), lower, upper)


@pytest.mark.parametrize(("seed", "bounded", "count"), [(0, None, 25), (1, None, 25), (2, None, 25), (3, None, 25),
                                                     (8, 7, 8), (9, 7, 8)])  # fmt: skip
def test_random_bounded_qps_match_the_enumeration(seed, bounded, count):
    """Random problems, ProxSuite capped or not: ok with the exact optimum where feasible, never ok where not.

    With 7 bounds the feasible set is often thin or empty: ProxSuite's infeasibility verdict is then
    sometimes wrong, and its multipliers mark rows away from their bounds.
    """
    rng = np.random.default_rng(seed)
    for _ in range(count):
        problem = random_problem(rng, bounded=bounded)
        solver = LoadSharingSolver(max_iter=int(rng.choice([1, 200])), max_iter_in=int(rng.choice([1, 50])))
        sol = solver.solve(problem)
        for k in range(len(problem)):
            with np.errstate(invalid="ignore"):
                found = exact_optimum(problem, k)
            if found is None:
                assert sol.status[k] != Status.OK
                continue
            x_exact, J_exact, _ = found
            assert sol.status[k] == Status.OK, (sol.status[k], sol.primal_residual[k], sol.dual_residual[k])
            assert abs(sol.objective[k] - J_exact) <= KKT * max(1.0, J_exact)
            assert np.abs(sol.x[k] - x_exact).max() <= 1e-8 * max(1.0, np.abs(problem.x0[k]).max())
