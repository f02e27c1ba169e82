"""A second, independent implementation of the limb, straight from the formulas of docs/conventions.md (numpy + scipy).

No Pinocchio and no limbmodel physics: only the coordinate names come from the package. The subject
(:class:`Subject`) is built here from a subject file's text (:func:`subject_from_toml`), with the
paper's numbers typed in again, so neither ``read_subject`` nor ``LimbParameters`` is trusted.
Forward kinematics is written from the frame chain of docs/conventions.md ("Frames"), the displacement is
``scipy.optimize.root`` from the previous frame, the three-actuator statics a dense 30×30 linear
solve of the 18 equilibrium equations and 12 frictionless conditions, and the multi-actuator QP a
dense KKT solve. SI inside.

This is the tests' one written-out copy of the statics (equilibrium, frictionless conditions,
potential): ``physics.py`` feeds the same functions a :class:`Pose` placed by Pinocchio, so that the
statics tests check the package at its own configurations against these equations.

Sign of a generalized force (the three-actuator efforts): the wrench the parent body of the
coordinate's joint exerts on its child, in the URDF's tree (ground → humerus → radius → wrist chain
→ robot plane; humerus → ulna → Cr chain), projected on the coordinate's motion direction about a
point on its axis. Prismatic coordinates move along −Y17 (h_D), −X10 (r1x) and −Y10 (r1y).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
from scipy.optimize import root

from limbmodel.names import COORDINATES

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

UNKNOWNS = tuple(f"theta{i}" for i in range(1, 11)) + ("theta12", "hD")
"""The 12 unknowns of the displacement analysis; the inputs are r1x, r1y and theta11."""

NATURAL_POSTURE_DEG = (6.0, 91.1, -85.7, -95.8, 5.8, -9.6, -95.0, 10.3, -9.7, -4.6, None, 91.0)
NATURAL_HD_M = 0.64e-3

JOINTS = ("12", "32", "42", "43", "13")
# coordinate -> (joint whose wrench it carries, sign of the parent -> child wrench)
COORDINATE_JOINT = {
    **dict.fromkeys(("theta1", "theta2", "theta3"), ("12", 1.0)),
    **dict.fromkeys(("theta4", "theta5", "theta6"), ("32", -1.0)),
    **dict.fromkeys(("theta7", "theta8"), ("42", -1.0)),
    **dict.fromkeys(("theta9", "hD", "theta10"), ("43", 1.0)),
    **dict.fromkeys(("theta11", "theta12", "r1x", "r1y"), ("13", -1.0)),
}
MOMENT_POINT = {"12": "A", "32": "B", "42": "C", "43": "Dr", "13": "E"}
PRISMATIC = ("hD", "r1x", "r1y")


# ---------------------------------------------------------------- the subject

PAPER_POINTS_MM = {  # docs/conventions.md, "Geometry and masses", in the frame named by the prefix
    "r3_AB": (23.85, 25.19, -297.21),
    "r3_AC": (0.81, 25.18, -303.29),
    "r3_2m": (-5.47, 8.88, -125.73),
    "r7_BD": (-18.34, -0.34, -278.11),
    "r7_BE": (16.65, 6.33, -283.46),
    "r7_3m": (-6.12, 9.79, -152.91),
    "r15_CD": (-19.63, -0.35, -282.94),
    "r15_4m": (7.08, -12.51, -89.33),
}


@dataclass
class Subject:
    """Bone vectors (m, in their bone frames), segment masses (kg) and gravity (m/s²)."""

    r3_AB: np.ndarray
    r3_AC: np.ndarray
    r3_2m: np.ndarray
    r7_BD: np.ndarray
    r7_BE: np.ndarray
    r7_3m: np.ndarray
    r15_CD: np.ndarray
    r15_4m: np.ndarray
    m2_kg: float
    m3_kg: float
    m4_kg: float
    gravity_m_s2: float

    @property
    def gravity(self) -> np.ndarray:
        """Gravity in frame 0 (Z0 up), m/s²."""
        return np.array([0.0, 0.0, -self.gravity_m_s2])


def subject_from_toml(text: str) -> Subject:
    """A subject from a subject file's text (docs/guide/subjects.md); an empty text is the paper's subject."""
    d = tomllib.loads(text)
    mass = d.get("mass_kg", 75.0)
    forearm = d.get("forearm_mass_fraction", 0.016) * mass
    share = d.get("radius_mass_share", 0.5)
    points = {}
    for name, mm in PAPER_POINTS_MM.items():
        scale = d.get("upper_arm_scale", 1.0) if name.startswith("r3_") else d.get("forearm_scale", 1.0)
        given = d.get("points_mm", {}).get(name)
        points[name] = np.array(given, float) * 1e-3 if given is not None else np.array(mm) * 1e-3 * scale
    return Subject(
        **points,
        m2_kg=d.get("upper_arm_mass_fraction", 0.028) * mass,
        m3_kg=share * forearm,
        m4_kg=(1.0 - share) * forearm,
        gravity_m_s2=d.get("gravity_m_s2", 9.81),
    )


# ---------------------------------------------------------------- rotations


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def Rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def Ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def Rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def elbow_rotation(r3_AB: np.ndarray, r3_AC: np.ndarray) -> np.ndarray:
    """R_3_4 = A Rz(180°), A the least rotation taking X onto e = unit(³r_AB − ³r_AC)."""
    e = (r3_AB - r3_AC) / np.linalg.norm(r3_AB - r3_AC)
    x = np.array([1.0, 0.0, 0.0])
    axis = np.cross(x, e)
    s, c = np.linalg.norm(axis), float(x @ e)
    k = skew(axis / s)
    return (np.eye(3) + s * k + (1.0 - c) * k @ k) @ Rz(np.pi)


def vee_skew(R: np.ndarray) -> np.ndarray:
    """The skew part of R as a vector: sin(angle)·axis, zero exactly when R = I near I."""
    return 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


# ---------------------------------------------------------------- kinematics


@dataclass
class Pose:
    """Joint centres, mass centres (m), the radius rotation and the coordinate axes of one configuration, frame 0.

    ``axes`` maps each coordinate to (a point on its axis, its unit motion direction): the rotation axis
    of an angle, the sliding direction of a length (:data:`PRISMATIC`).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Du: np.ndarray
    Dr: np.ndarray
    E: np.ndarray
    com2: np.ndarray
    com3: np.ndarray
    com4: np.ndarray
    R07: np.ndarray
    axes: dict


def bone_points(p: Subject, A: np.ndarray, R03: np.ndarray, R07: np.ndarray, R015: np.ndarray) -> dict:
    """J_A ... J_E and the mass centres (m, frame 0) from the bones' rotations and the subject's vectors."""
    B = A + R03 @ p.r3_AB
    C = A + R03 @ p.r3_AC
    return {
        "A": A, "B": B, "C": C,
        "Du": C + R015 @ p.r15_CD, "Dr": B + R07 @ p.r7_BD, "E": B + R07 @ p.r7_BE,
        "com2": A + R03 @ p.r3_2m, "com3": B + R07 @ p.r7_3m, "com4": C + R015 @ p.r15_4m,
    }  # fmt: skip


def frames(p: Subject, q: dict[str, float]) -> dict[str, np.ndarray]:
    """R_0_i of the frames of both open chains (docs/conventions.md, "Frames") at coordinates q (rad), keyed by i."""
    R = {"1": Rz(q["theta1"])}
    R["2"] = R["1"] @ Rx(q["theta2"])
    R["3"] = R["2"] @ Rz(q["theta3"])
    R["4"] = R["3"] @ elbow_rotation(p.r3_AB, p.r3_AC)
    R["5"] = R["4"] @ Rx(q["theta4"])
    R["6"] = R["5"] @ Ry(q["theta5"])
    R["7"] = R["6"] @ Rz(q["theta6"])
    R["14"] = R["4"] @ Rx(q["theta7"])
    R["15"] = R["14"] @ Ry(q["theta8"])
    R["17"] = R["15"] @ Rz(q["theta9"])
    R["19"] = R["17"] @ Ry(q["theta10"])
    R["9"] = R["7"] @ Rz(q["theta11"])
    R["9'"] = R["9"] @ Rx(-np.pi / 2)  # theta12 turns about its Z
    R["10"] = R["9'"] @ Rz(q["theta12"])
    return R


def slider_origin(Du: np.ndarray, R017: np.ndarray, hD_m: float) -> np.ndarray:
    """O_18, the end of the h_D slide from J_Du along −Y17 (m, frame 0)."""
    return Du - hD_m * R017[:, 1]


def pose(p: Subject, q: dict[str, float]) -> Pose:
    """Forward kinematics of both open chains (docs/conventions.md, "Frames") at coordinates q (rad, m)."""
    R = frames(p, q)
    x = bone_points(p, np.zeros(3), R["3"], R["7"], R["15"])
    A, B, C, Du, E = x["A"], x["B"], x["C"], x["Du"], x["E"]
    X, Y, Z = 0, 1, 2
    axes = {
        "theta1": (A, R["1"][:, Z]),
        "theta2": (A, R["1"][:, X]),
        "theta3": (A, R["2"][:, Z]),
        "theta4": (B, R["4"][:, X]),
        "theta5": (B, R["5"][:, Y]),
        "theta6": (B, R["6"][:, Z]),
        "theta7": (C, R["4"][:, X]),
        "theta8": (C, R["14"][:, Y]),
        "theta9": (Du, R["15"][:, Z]),
        "hD": (Du, -R["17"][:, Y]),
        "theta10": (slider_origin(Du, R["17"], q["hD"]), R["17"][:, Y]),
        "theta11": (E, R["7"][:, Z]),
        "theta12": (E, R["9'"][:, Z]),
        "r1x": (E, -R["10"][:, X]),
        "r1y": (E, -R["10"][:, Y]),
    }
    return Pose(**x, R07=R["7"], axes=axes)


def closure(p: Subject, q: dict[str, float], r1z_m: float) -> np.ndarray:
    """The 12 loop-closure residuals (m, and sin of the rotation error): loop 2 then loop 1."""
    R = frames(p, q)
    x = bone_points(p, np.zeros(3), R["3"], R["7"], R["15"])
    O18 = slider_origin(x["Du"], R["17"], q["hD"])
    r1 = np.array([q["r1x"], q["r1y"], r1z_m])
    return np.concatenate([O18 - x["Dr"], vee_skew(R["7"].T @ R["19"]), x["E"] - r1, vee_skew(R["10"])])


def solve_closure(
    p: Subject, fixed: dict[str, float], free: tuple[str, ...], x0: np.ndarray, r1z_m: float
) -> tuple[np.ndarray, float]:
    """Solve the 12 closure equations for the 12 ``free`` coordinates; returns (x, max |residual|)."""

    def residual(x):
        return closure(p, {**fixed, **dict(zip(free, x, strict=True))}, r1z_m)

    sol = root(residual, x0, method="hybr", options={"xtol": 1e-15, "maxfev": 20000})
    x = sol.x
    return x, float(np.max(np.abs(residual(x))))


def natural_posture(theta11_rad: float) -> np.ndarray:
    """The natural initial posture (conventions) for the 12 unknowns, rad and m."""
    deg = dict(zip((f"theta{i}" for i in range(1, 13)), NATURAL_POSTURE_DEG, strict=True))
    return np.array([NATURAL_HD_M if n == "hD" else np.deg2rad(deg[n]) for n in UNKNOWNS])


def displacement(p: Subject, inputs: np.ndarray, r1z_m: float, tol: float = 1e-11) -> np.ndarray:
    """q (N, 15) in COORDINATES order for inputs (N, 3) = [r1x m, r1y m, theta11 rad]; NaN rows failed.

    The first frame starts from the natural posture, every later one from the previous solution.
    """
    out = np.full((len(inputs), len(COORDINATES)), np.nan)
    x = natural_posture(inputs[0, 2])
    for k, (r1x, r1y, th11) in enumerate(inputs):
        fixed = {"r1x": r1x, "r1y": r1y, "theta11": th11}
        xk, res = solve_closure(p, fixed, UNKNOWNS, x, r1z_m)
        if res > tol:
            continue
        x = xk
        q = {**fixed, **dict(zip(UNKNOWNS, x, strict=True))}
        out[k] = [q[c] for c in COORDINATES]
    return out


# ---------------------------------------------------------------- statics


def _block(i: int) -> slice:
    return slice(3 * i, 3 * i + 3)


EQUATIONS = ("humerus_F", "humerus_T", "ulna_F", "ulna_T", "radius_F", "radius_T")
"""The rows of :func:`equilibrium`, three each: forces, and moments about J_A, J_C, J_B."""


def wrench_columns(joints=JOINTS) -> list[str]:
    """CSV column names F12x_N ... T13z_Nm (docs/guide/results.md), in order."""
    return [f"{k}{j}{a}_{'N' if k == 'F' else 'Nm'}" for j in joints for k in "FT" for a in "xyz"]


def equilibrium(p: Subject, P: Pose, Fd_N, Td7_Nm, k: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The 18 equilibrium equations (the paper's eqs. 3-8) as M x = b, x = (F12, T12, F32, T32, ..., F13, T13).

    Rows in :data:`EQUATIONS` order; F_ij is what link i exerts on link j (N, N·m), the load F_d, T_d
    (T_d given in frame 7) scaled by k.
    """
    g = p.gravity
    Fd = k * np.asarray(Fd_N, float)
    Td = k * (P.R07 @ np.asarray(Td7_Nm, float))
    F12, T12, F32, T32, F42, T42, F43, T43, F13, T13 = range(10)
    M = np.zeros((18, 30))
    b = np.zeros(18)
    I3 = np.eye(3)

    def put(row: int, var: int, m: np.ndarray) -> None:
        M[_block(row), _block(var)] += m

    # humerus, about J_A
    put(0, F12, I3), put(0, F32, I3), put(0, F42, I3)
    b[_block(0)] = -p.m2_kg * g
    put(1, T12, I3), put(1, T32, I3), put(1, T42, I3)
    put(1, F32, skew(P.B - P.A)), put(1, F42, skew(P.C - P.A))
    b[_block(1)] = -np.cross(P.com2 - P.A, p.m2_kg * g)
    # ulna, about J_C
    put(2, F42, -I3), put(2, F43, -I3)
    b[_block(2)] = -p.m4_kg * g
    put(3, T42, -I3), put(3, T43, -I3), put(3, F43, -skew(P.Dr - P.C))
    b[_block(3)] = -np.cross(P.com4 - P.C, p.m4_kg * g)
    # radius, about J_B
    put(4, F32, -I3), put(4, F43, I3), put(4, F13, I3)
    b[_block(4)] = -Fd - p.m3_kg * g
    put(5, T32, -I3), put(5, T43, I3), put(5, T13, I3)
    put(5, F43, skew(P.Dr - P.B)), put(5, F13, skew(P.E - P.B))
    b[_block(5)] = -Td - np.cross(P.E - P.B, Fd) - np.cross(P.com3 - P.B, p.m3_kg * g)
    return M, b


def potential(p: Subject, P: Pose, Fd_N) -> float:
    """-sum_i m_i g·c_i - F_d·J_E (J): the translational part of the potential of gravity and the load."""
    g = p.gravity
    return float(-(p.m2_kg * g @ P.com2 + p.m3_kg * g @ P.com3 + p.m4_kg * g @ P.com4) - np.asarray(Fd_N, float) @ P.E)


def generalized_force_rows(P: Pose) -> dict[str, np.ndarray]:
    """Per coordinate, the row g (30,) with g·x = its generalized force (the paper's eqs. 9-23)."""
    points = {"A": P.A, "B": P.B, "C": P.C, "Dr": P.Dr, "E": P.E}
    rows = {}
    for name in COORDINATES:
        joint, sign = COORDINATE_JOINT[name]
        point, direction = P.axes[name]
        j = JOINTS.index(joint)
        g = np.zeros(30)
        if name in PRISMATIC:
            g[_block(2 * j)] = sign * direction
        else:  # (T + (c - point) × F)·axis, c the torque's moment point
            c = points[MOMENT_POINT[joint]]
            g[_block(2 * j + 1)] = sign * direction
            g[_block(2 * j)] = sign * np.cross(direction, c - point)  # a·(r × F) = (a × r)·F
        rows[name] = g
    return rows


def three_actuator(p: Subject, q: dict, Fd_N, Td7_Nm, actuators, k: float = 1.0):
    """(x (30,), tau (3,), cond) of the three-actuator system: a dense 30×30 solve."""
    P = pose(p, q)
    M, b = equilibrium(p, P, Fd_N, Td7_Nm, k)
    rows = generalized_force_rows(P)
    free = [rows[c] for c in COORDINATES if c not in actuators]
    system = np.vstack([M, *free])
    rhs = np.concatenate([b, np.zeros(len(free))])
    x = np.linalg.solve(system, rhs)
    tau = np.array([rows[c] @ x for c in actuators])
    return x, tau, float(np.linalg.cond(system))


def multi_actuator(p: Subject, q: dict, Fd_N, Td7_Nm, k: float = 1.0, s1=0.01, w=(1.0,) * 5):
    """(x (24,), J) of the load-sharing QP (docs/conventions.md) with F13 = T13 = 0: a dense KKT solve."""
    P = pose(p, q)
    M, b = equilibrium(p, P, Fd_N, Td7_Nm, k)
    A = M[:, :24]
    h = np.zeros(24)
    # blocks of x: F12 T12 F32 T32 F42 T42 F43 T43
    h[_block(6)] = s1**2 * w[0]  # F43
    h[_block(1)] = w[1]  # T12
    h[_block(3)] = w[2]  # T32
    h[_block(7)] = w[3]  # T43
    h[_block(5)] = w[4]  # T42
    kkt = np.block([[2.0 * np.diag(h), A.T], [A, np.zeros((18, 18))]])
    sol = np.linalg.solve(kkt, np.concatenate([np.zeros(24), b]))
    x = sol[:24]
    return x, float(x @ (h * x))
