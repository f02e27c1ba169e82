"""Independent statics of the limb, written straight from MODEL_SPEC §5 in numpy.

Shared by ``test_statics.py`` and ``test_sharing.py`` so the equations are written once.
Only Pinocchio's joint placements (rotations R_0_3, R_0_7, R_0_15 and joint axes) are read
from the model; the moment arms, mass centres and equilibrium equations are built here
from :mod:`limbmodel.model.params`. Every vector is in frame 0, SI units.

Sign convention for generalized forces: for coordinate q_i of a joint between a parent
body P and a child body C (parent = closer to the ground in the URDF tree), the
generalized force is the wrench that P exerts on C, projected on the coordinate's motion
direction and taken about a point on its axis. This is the convention of ``pinocchio.rnea``
and hence of the reported actuator efforts: tau_i = dV/dq_i along the closed motion, with
V = -sum_i m_i g·c_i - F_d·J_E - T_d0·phi_radius (the potential of gravity and of the
robot load, the latter held constant in frame 0).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from limbmodel.model.limb import LimbModel
from limbmodel.names import COORDINATES, INPUTS
from limbmodel.physics.kinematics import DisplacementSolver, Motion, SolverSettings
from limbmodel.status import Status

# Coordinate -> (joint of the paper whose wrench it carries, sign of the parent->child wrench).
# F_ij is what link i exerts on link j. S chain: ground (1) -> humerus (2); elbow spherical:
# humerus (2) -> radius (3), parent->child wrench = F23 = -F32; universal: humerus -> ulna, -F42;
# Cr chain: ulna (4) -> radius (3), +F43 (about J_Dr); F_R chain: radius (3) -> ground (1), -F13.
COORDINATE_JOINT: dict[str, tuple[str, float]] = {
    "theta1": ("12", 1.0),
    "theta2": ("12", 1.0),
    "theta3": ("12", 1.0),
    "theta4": ("32", -1.0),
    "theta5": ("32", -1.0),
    "theta6": ("32", -1.0),
    "theta7": ("42", -1.0),
    "theta8": ("42", -1.0),
    "theta9": ("43", 1.0),
    "hD": ("43", 1.0),
    "theta10": ("43", 1.0),
    "theta11": ("13", -1.0),
    "theta12": ("13", -1.0),
    "r1x": ("13", -1.0),
    "r1y": ("13", -1.0),
}

WRENCH_COLUMNS_JOINTS = ("12", "32", "42", "43", "13")
TOL = 1e-9  # N, N·m: the tolerance of every equilibrium / frictionless check


def tolerance(mag: float, closure: float = 0.0) -> float:
    """1e-9 absolute, loosened by 1e-13 relative for ill-conditioned (large-force) frames.

    ``closure`` is the configuration's closure residual (m, rad): eqs. (3)-(8) and the
    joint axes hold exactly only on a closed loop, so a force of size ``mag`` leaves a
    moment error of about ``mag * closure``. The demo motion is closed to 1e-10, the
    configurations the tests generate to 1e-12.
    """
    return TOL + (1e-13 + closure) * mag


def wrench_columns(joints=WRENCH_COLUMNS_JOINTS) -> list[str]:
    """CSV column names F12x_N ... T13z_Nm (spec §7), in order."""
    return [f"{k}{j}{a}_{'N' if k == 'F' else 'Nm'}" for j in joints for k in "FT" for a in "xyz"]


@dataclass
class Geometry:
    """Points (m) and rotations of one configuration, in frame 0 (spec §2-3)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Du: np.ndarray
    Dr: np.ndarray
    E: np.ndarray
    com2: np.ndarray
    com3: np.ndarray
    com4: np.ndarray
    R03: np.ndarray
    R07: np.ndarray
    R015: np.ndarray


def geometry(limb: LimbModel, q: np.ndarray) -> Geometry:
    """Joint centres and mass centres from the body rotations and the paper's vectors."""
    model, data = limb.model, limb.data
    pin.forwardKinematics(model, data, q)
    p = limb.params
    jid = model.getJointId
    R03 = data.oMi[jid("theta3")].rotation.copy()
    R07 = data.oMi[jid("theta6")].rotation.copy()
    R015 = data.oMi[jid("theta8")].rotation.copy()
    A = data.oMi[jid("theta1")].translation.copy()
    B = A + R03 @ p.r3_AB
    C = A + R03 @ p.r3_AC
    return Geometry(
        A=A,
        B=B,
        C=C,
        Du=C + R015 @ p.r15_CD,
        Dr=B + R07 @ p.r7_BD,
        E=B + R07 @ p.r7_BE,
        com2=A + R03 @ p.r3_2m,
        com3=B + R07 @ p.r7_3m,
        com4=C + R015 @ p.r15_4m,
        R03=R03,
        R07=R07,
        R015=R015,
    )


def wrenches_from_frame(frame: np.ndarray, joints=WRENCH_COLUMNS_JOINTS) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{'12': (F, T), ...} from a (n_joints, 6) array of (F, T) rows."""
    return {j: (np.asarray(frame[k, :3], float), np.asarray(frame[k, 3:], float)) for k, j in enumerate(joints)}


def wrenches_from_vector(x: np.ndarray, joints=("12", "32", "42", "43")) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{'12': (F, T), ...} from the QP vector x (F12, T12, F32, T32, ...)."""
    return wrenches_from_frame(np.asarray(x, float).reshape(len(joints), 6), joints)


def equilibrium_residuals(
    limb: LimbModel, q: np.ndarray, w: dict, Fd_N: np.ndarray, Td7_Nm: np.ndarray
) -> dict[str, np.ndarray]:
    """Residuals (N, N·m) of spec eqs. (3)-(8); F13 = T13 = 0 when '13' is absent (eqs. 25-26).

    Keys: humerus_F, humerus_T (about J_A), ulna_F, ulna_T (about J_C), radius_F, radius_T (about J_B).
    """
    p = limb.params
    g = np.array([0.0, 0.0, -9.81])
    m2, m3, m4 = p.m2_kg, p.m3_kg, p.m4_kg
    G = geometry(limb, q)
    Fd = np.asarray(Fd_N, float)
    Td = G.R07 @ np.asarray(Td7_Nm, float)
    F12, T12 = w["12"]
    F32, T32 = w["32"]
    F42, T42 = w["42"]
    F43, T43 = w["43"]
    F13, T13 = w.get("13", (np.zeros(3), np.zeros(3)))
    x = np.cross
    return {
        "humerus_F": F12 + F32 + F42 + m2 * g,
        "humerus_T": T12 + T32 + T42 + x(G.B - G.A, F32) + x(G.C - G.A, F42) + x(G.com2 - G.A, m2 * g),
        "ulna_F": -F42 - F43 + m4 * g,
        "ulna_T": -T42 - T43 - x(G.Dr - G.C, F43) + x(G.com4 - G.C, m4 * g),
        "radius_F": -F32 + F43 + F13 + Fd + m3 * g,
        "radius_T": -T32 + T43 + T13 + Td + x(G.Dr - G.B, F43) + x(G.E - G.B, F13 + Fd) + x(G.com3 - G.B, m3 * g),
    }


def max_equilibrium_residual(limb, q, w, Fd_N, Td7_Nm) -> float:
    """Largest absolute component of :func:`equilibrium_residuals`."""
    return max(float(np.max(np.abs(r))) for r in equilibrium_residuals(limb, q, w, Fd_N, Td7_Nm).values())


MOMENT_POINT = {"12": "A", "32": "B", "42": "C", "43": "Dr", "13": "E"}
"""The point each joint torque is taken about (spec §5)."""


def coordinate_axes(limb: LimbModel, q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """For each coordinate: (point on its axis, linear direction, angular direction), frame 0.

    A revolute coordinate has linear direction 0 and its unit axis as angular direction,
    a prismatic one the reverse. Read from Pinocchio's joint placements: the joint's own
    column of its LOCAL_WORLD_ALIGNED Jacobian, about the joint origin.
    """
    model, data = limb.model, limb.data
    pin.computeJointJacobians(model, data, q)
    out = {}
    for name in COORDINATES:
        jid = model.getJointId(name)
        col = pin.getJointJacobian(model, data, jid, pin.LOCAL_WORLD_ALIGNED)[:, model.idx_vs[jid]]
        out[name] = (data.oMi[jid].translation.copy(), col[:3].copy(), col[3:].copy())
    return out


def generalized_forces(limb: LimbModel, q: np.ndarray, w: dict) -> dict[str, float]:
    """Generalized force of the joint wrenches along every coordinate (spec eqs. 9-23).

    The parent->child wrench of the coordinate's joint, with its torque carried from the
    joint's moment point to the coordinate's own axis point, projected on its direction.
    E.g. theta9: (T43 + (J_Dr - J_Du) x F43)·Z16; hD: F43·(-Y17); r1x: -F13·(-X10).
    """
    G = geometry(limb, q)
    axes = coordinate_axes(limb, q)
    zero = (np.zeros(3), np.zeros(3))
    out = {}
    for name, (joint, sign) in COORDINATE_JOINT.items():
        F, T = w.get(joint, zero)
        point, lin, ang = axes[name]
        c = getattr(G, MOMENT_POINT[joint])
        t_axis = T + np.cross(c - point, F)
        out[name] = sign * float(lin @ F + ang @ t_axis)
    return out


def rotz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def potential_terms(limb: LimbModel, q: np.ndarray, Fd_N: np.ndarray) -> tuple[float, np.ndarray]:
    """(-sum m_i g·c_i - F_d·J_E, R_0_7) at q: the translational part of V and the radius rotation."""
    p = limb.params
    g = np.array([0.0, 0.0, -9.81])
    G = geometry(limb, q)
    v = -(p.m2_kg * g @ G.com2 + p.m3_kg * g @ G.com3 + p.m4_kg * g @ G.com4) - np.asarray(Fd_N, float) @ G.E
    return float(v), G.R07


def stacked_equilibrium(res: dict[str, np.ndarray]) -> np.ndarray:
    """The 18 residuals in the order humerus F, T; ulna F, T; radius F, T."""
    keys = ("humerus_F", "humerus_T", "ulna_F", "ulna_T", "radius_F", "radius_T")
    return np.concatenate([res[k] for k in keys])


def sub_motion(motion: Motion, rows) -> Motion:
    """The frames ``rows`` (index array or slice) of a motion, as a new Motion."""
    return dataclasses.replace(
        motion,
        t_s=motion.t_s[rows].copy(),
        q=motion.q[rows].copy(),
        closure_residual=motion.closure_residual[rows].copy(),
        status=motion.status[rows].copy(),
        iterations=motion.iterations[rows].copy(),
    )


def perturbed_configuration(
    limb: LimbModel, q0: np.ndarray, offsets, locked=INPUTS, tolerance: float = 1e-12
) -> np.ndarray | None:
    """A closed configuration near q0: the ``locked`` coordinates moved by ``offsets``, closure re-solved.

    Returns None if the solver does not converge or leaves the anatomical branch (|hD| > 5 mm).
    """
    solver = DisplacementSolver(limb, locked, SolverSettings(tolerance=tolerance))
    idx = limb.indices(locked)
    sol = solver.solve(q0, q0[idx] + np.asarray(offsets, float))
    if sol.status != Status.OK or abs(sol.q[limb.index("hD")]) > 5e-3:
        return None
    return sol.q
