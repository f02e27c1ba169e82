"""The package's configurations, fed to the tests' independent statics (``independent.py``).

Shared by ``test_statics.py``, ``test_sharing.py`` and ``test_dynamics.py``. Only Pinocchio's joint
placements are read from the model: the bone rotations R_0_3, R_0_7, R_0_15 (which, with the subject's
vectors, place the joint and mass centres by :func:`independent.bone_points`) and each coordinate's axis
(its joint's Jacobian column). The equilibrium equations, the frictionless conditions and the potential
are :mod:`independent`'s, with masses, vectors and gravity from ``limb.params``. Every vector is in
frame 0, SI units.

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

import independent as ind
import numpy as np
import pinocchio as pin
from independent import EQUATIONS, JOINTS, PRISMATIC, Pose

from limbmodel.model.limb import LimbModel
from limbmodel.model.params import LimbParameters
from limbmodel.names import COORDINATES, INPUTS
from limbmodel.physics.kinematics import DisplacementSolver, Motion, SolverSettings
from limbmodel.status import Status

TOL = 1e-9  # N, N·m: the tolerance of every equilibrium / frictionless check


def tolerance(mag: float, closure: float = 0.0) -> float:
    """1e-9 absolute, loosened by 1e-13 relative for ill-conditioned (large-force) frames.

    ``closure`` is the configuration's closure residual (m, rad): eqs. (3)-(8) and the
    joint axes hold exactly only on a closed loop, so a force of size ``mag`` leaves a
    moment error of about ``mag * closure``. The demo motion is closed to 1e-10, the
    configurations the tests generate to 1e-12.
    """
    return TOL + (1e-13 + closure) * mag


def subject(params: LimbParameters) -> ind.Subject:
    """The package's subject (bone vectors, segment masses, gravity) as :class:`independent.Subject`."""
    return ind.Subject(
        **{name: np.asarray(getattr(params, name), float) for name in ind.PAPER_POINTS_MM},
        m2_kg=params.m2_kg,
        m3_kg=params.m3_kg,
        m4_kg=params.m4_kg,
        gravity_m_s2=params.gravity_m_s2,
    )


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


def pose(limb: LimbModel, q: np.ndarray) -> Pose:
    """The configuration q placed by Pinocchio: bone rotations and coordinate axes from its joints.

    Each axis is the coordinate's motion direction: the linear column of a prismatic joint, the angular
    column of a revolute one; the other column must vanish (checked here, to 1e-12).
    """
    axes = {}
    for name, (point, lin, ang) in coordinate_axes(limb, q).items():  # runs forwardKinematics at q
        direction, other = (lin, ang) if name in PRISMATIC else (ang, lin)
        assert np.linalg.norm(other) <= 1e-12, (name, lin, ang)
        axes[name] = (point, direction)
    oMi, jid = limb.data.oMi, limb.model.getJointId
    R03, R07, R015 = (oMi[jid(j)].rotation.copy() for j in ("theta3", "theta6", "theta8"))  # humerus, radius, ulna
    points = ind.bone_points(subject(limb.params), oMi[jid("theta1")].translation.copy(), R03, R07, R015)
    return Pose(**points, R07=R07, axes=axes)


def wrenches_from_frame(frame: np.ndarray, joints=JOINTS) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{'12': (F, T), ...} from a (n_joints, 6) array of (F, T) rows."""
    return {j: (np.asarray(frame[k, :3], float), np.asarray(frame[k, 3:], float)) for k, j in enumerate(joints)}


def wrenches_from_vector(x: np.ndarray, joints=("12", "32", "42", "43")) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{'12': (F, T), ...} from the QP vector x (F12, T12, F32, T32, ...)."""
    return wrenches_from_frame(np.asarray(x, float).reshape(len(joints), 6), joints)


def wrench_vector(w: dict) -> np.ndarray:
    """x (30,) = (F12, T12, ..., F13, T13) of :func:`independent.equilibrium`; a joint absent from w is 0."""
    zero = (np.zeros(3), np.zeros(3))
    return np.concatenate([np.concatenate(w.get(j, zero)) for j in JOINTS]).astype(float)


def equilibrium_system(limb: LimbModel, q: np.ndarray, Fd_N, Td7_Nm) -> tuple[np.ndarray, np.ndarray]:
    """(M (18, 30), b) of :func:`independent.equilibrium` at Pinocchio's placement of q, the package's subject."""
    return ind.equilibrium(subject(limb.params), pose(limb, q), Fd_N, Td7_Nm)


def equilibrium_residuals(
    limb: LimbModel, q: np.ndarray, w: dict, Fd_N: np.ndarray, Td7_Nm: np.ndarray
) -> dict[str, np.ndarray]:
    """Residuals M x - b (N, N·m) of the paper's eqs. (3)-(8) at q; F13 = T13 = 0 when '13' is absent (eqs. 25-26).

    Keys: humerus_F, humerus_T (about J_A), ulna_F, ulna_T (about J_C), radius_F, radius_T (about J_B).
    """
    M, b = equilibrium_system(limb, q, Fd_N, Td7_Nm)
    return dict(zip(EQUATIONS, (M @ wrench_vector(w) - b).reshape(6, 3), strict=True))


def max_equilibrium_residual(limb, q, w, Fd_N, Td7_Nm) -> float:
    """Largest absolute component of :func:`equilibrium_residuals`."""
    return max(float(np.max(np.abs(r))) for r in equilibrium_residuals(limb, q, w, Fd_N, Td7_Nm).values())


def generalized_forces(limb: LimbModel, q: np.ndarray, w: dict) -> dict[str, float]:
    """Generalized force of the joint wrenches along every coordinate (the paper's eqs. 9-23), at Pinocchio's axes.

    The parent->child wrench of the coordinate's joint, with its torque carried from the
    joint's moment point to the coordinate's own axis point, projected on its direction
    (:func:`independent.generalized_force_rows`).
    """
    x = wrench_vector(w)
    return {name: float(row @ x) for name, row in ind.generalized_force_rows(pose(limb, q)).items()}


def potential_terms(limb: LimbModel, q: np.ndarray, Fd_N: np.ndarray) -> tuple[float, np.ndarray]:
    """(-sum m_i g·c_i - F_d·J_E, R_0_7) at q: the translational part of V and the radius rotation."""
    P = pose(limb, q)
    return ind.potential(subject(limb.params), P, Fd_N), P.R07


BONES = {"humerus": ("theta3", "A"), "radius": ("theta6", "B"), "ulna": ("theta8", "C")}
"""Each bone: the joint whose body carries its inertia, and the point its moment residual is about."""


def inertial_wrenches(limb: LimbModel, q, v, a) -> dict[str, np.ndarray]:
    """Each bone's rate of momentum, frame 0: m a_com and, about the residual's point P,
    I_c α + ω × I_c ω + (c - P) × m a_com (N, N·m). From Pinocchio's body velocity and
    spatial acceleration (frame of the joint, about its origin) and the model's inertias."""
    model, data = limb.model, limb.data
    P = pose(limb, q)
    pin.forwardKinematics(model, data, q, v, a)
    out = {}
    for bone, (joint, point) in BONES.items():
        jid = model.getJointId(joint)
        inertia, R = model.inertias[jid], data.oMi[jid].rotation
        m, c, Ic = inertia.mass, inertia.lever, inertia.inertia  # about the mass centre, joint frame
        w, v_o = data.v[jid].angular, data.v[jid].linear
        alpha, a_o = data.a[jid].angular, data.a[jid].linear + np.cross(w, v_o)  # classical origin acceleration
        a_c = a_o + np.cross(alpha, c) + np.cross(w, np.cross(w, c))
        com = data.oMi[jid].translation + R @ c
        force = m * R @ a_c
        moment = R @ (Ic @ alpha + np.cross(w, Ic @ w)) + np.cross(com - getattr(P, point), force)
        out[f"{bone}_F"], out[f"{bone}_T"] = force, moment
    return out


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


class LoopWrenchRnea:
    """The tests' other route to the joint wrenches: ``pinocchio.rnea`` with the loop wrenches as external forces.

    The package adds the loop wrenches linearly to the cut tree's (``Statics.loop_wrench_maps``); here
    they are applied as forces on the cut frames' bodies and Pinocchio carries them to every joint.
    :meth:`update` sets q, the robot load (``Fd_N`` frame 0, N; ``Td7_Nm`` frame 7, N·m) and the rates;
    :meth:`joint_wrenches` runs rnea with loop wrenches ``lam`` (12, each cut's c1 frame) and fills
    ``out`` (5, 6) with the reported joints' (F, T) in frame 0, returning the joint efforts tau.
    """

    def __init__(self, limb: LimbModel):
        from limbmodel.physics.statics import RADIUS_JOINT, WRENCH_JOINTS

        self.limb = limb
        model = limb.model
        self.data = model.createData()
        self.radius = model.getJointId(RADIUS_JOINT)
        self.wrench_ids = [model.getJointId(WRENCH_JOINTS[k][0]) for k in JOINTS]
        self.signs = [WRENCH_JOINTS[k][1] for k in JOINTS]
        self.load = np.zeros(6)
        self.v = self.a = np.zeros(model.nv)

    def update(self, q, Fd_N, Td7_Nm, velocity=None, acceleration=None) -> None:
        model, data = self.limb.model, self.data
        pin.forwardKinematics(model, data, q)
        f7 = data.oMi[self.radius].rotation.T @ np.asarray(Fd_N, float)
        self.load = np.r_[f7, np.asarray(Td7_Nm, float) + np.cross(self.limb.params.r7_BE, f7)]
        self.v = np.zeros(model.nv) if velocity is None else np.asarray(velocity, float)
        self.a = np.zeros(model.nv) if acceleration is None else np.asarray(acceleration, float)

    def joint_wrenches(self, q, lam, out) -> np.ndarray:
        model, data = self.limb.model, self.data
        pin.forwardKinematics(model, data, q)
        f = np.zeros((model.njoints, 6))
        f[self.radius] += self.load
        for k, c in enumerate(self.limb.closures):
            cm, cd = c.model, c.data
            cm.calc(model, data, cd)
            lam_k = np.asarray(lam[6 * k : 6 * k + 6], float)
            # J_cᵀ λ: frame c2's body receives λ carried from c1 to c2, frame c1's body receives −λ.
            f[cm.joint2_id] += cm.joint2_placement.dualAction @ (cd.c1Mc2.action.T @ lam_k)
            if cm.joint1_id > 0:
                f[cm.joint1_id] -= cm.joint1_placement.dualAction @ lam_k
        fext = pin.StdVec_Force()
        for row in f:
            fext.append(pin.Force(row))
        tau = pin.rnea(model, data, q, self.v, self.a, fext).copy()
        for i, (jid, sign) in enumerate(zip(self.wrench_ids, self.signs, strict=True)):
            rot = data.oMi[jid].rotation
            out[i, :3] = sign * rot @ data.f[jid].linear
            out[i, 3:] = sign * rot @ data.f[jid].angular
        return tau
