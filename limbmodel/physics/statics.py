"""Quasi-static equilibrium with loop-closure forces, in Pinocchio.

Equilibrium of the cut tree reads ``tau = g(q) - J_load^T w_load - J_c^T lambda``
(``rnea`` at zero velocity with the loads as external forces), where ``J_c`` is
the relative-twist Jacobian of the two loop closures and ``lambda`` (12) their
constraint wrenches. In the three-actuator analysis, ``tau = 0`` on the 12
frictionless coordinates fixes ``lambda``; ``rnea``'s ``data.f`` then carries every
joint wrench, converted here to frame 0 about each joint centre (spec §5).
Given joint velocities and accelerations, ``rnea(q, v, a, f_ext)`` adds each body's
inertial wrench and the same equations are Newton–Euler's (spec §8).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import pinocchio as pin

from limbmodel.errors import InvalidParameterError
from limbmodel.model.limb import LimbModel
from limbmodel.names import DEFAULT_ACTUATORS, THREE_ACTUATOR_JOINTS, TRANSLATIONS
from limbmodel.names import DEFAULT_SINGULAR_COND as DEFAULT_SINGULAR_COND
from limbmodel.physics.closure import ClosureEvaluator
from limbmodel.physics.kinematics import Motion, validate_coordinate_set
from limbmodel.physics.linalg import LU, cross
from limbmodel.physics.results import JointWrenches, ThreeActuatorResult
from limbmodel.status import Status

# Joint wrench F_ij, T_ij <- sign * data.f[joint], rotated to frame 0. data.f[j] is the wrench the
# parent side exerts on joint j's subtree, about joint j's origin (the joint centre).
WRENCH_JOINTS: dict[str, tuple[str, float]] = {
    "12": ("theta3", 1.0),  # ground -> humerus, about J_A
    "32": ("theta4", -1.0),  # radius -> humerus, about J_B
    "42": ("theta7", -1.0),  # ulna -> humerus, about J_C
    "43": ("theta10", 1.0),  # ulna -> radius through the Cr joint, about J_Dr
    "13": ("theta11", -1.0),  # ground -> radius through the F_R joint, about J_E
}
RADIUS_JOINT = "theta6"

WORKING_PRECISION_COND = 1.0 / np.finfo(float).eps
"""A frame whose dimensionless condition number reaches 1/eps (≈ 4.5e15) is singular whatever
``singular_cond``: its loop wrenches have no correct digit left."""


class Statics:
    """Equilibrium terms of the limb at a closed configuration, reusing one Pinocchio Data.

    Call :meth:`update` with q and the robot load (and optionally the joint velocity and
    acceleration), then read ``open_tree_torque`` (nq, ``g(q) - J_loadᵀ w_load``, plus the
    inertial terms ``M(q) a + C(q, v) v`` when moving; N·m or N) and ``constraint_jacobian``
    (12, nq). :meth:`joint_wrenches` runs ``rnea`` with given loop-closure wrenches and
    returns the joint wrenches in frame 0.
    """

    def __init__(self, limb: LimbModel):
        self.limb = limb
        model = limb.model
        self.closure = ClosureEvaluator(limb)
        self.radius_joint = model.getJointId(RADIUS_JOINT)
        self.r7_BE = limb.params.r7_BE
        self.fext = pin.StdVec_Force()
        for _ in range(model.njoints):
            self.fext.append(pin.Force.Zero())
        self._zero = np.zeros(model.nv)
        self._zero6 = np.zeros(6)
        self._v = self._a = self._zero  # joint velocity and acceleration of the last update

        # Per closure: its rows in lambda, its data, then each side's joint and the dual action of its
        # placement (the force map from the cut frame to the joint; None when it is the identity).
        # A side on the universe (joint 0) is dropped: rnea ignores forces on it.
        def dual(placement: pin.SE3) -> np.ndarray | None:
            return None if placement.isIdentity() else placement.dualAction

        self._closure_maps = [
            (slice(6 * k, 6 * k + 6), c.data, c.model.joint1_id, dual(c.model.joint1_placement),
             c.model.joint2_id, dual(c.model.joint2_placement))
            for k, c in enumerate(limb.closures)
        ]  # fmt: skip
        loaded = {self.radius_joint}
        loaded |= {j for c in limb.closures for j in (c.model.joint1_id, c.model.joint2_id)}
        self._loaded = sorted(loaded - {0})  # joint 0 is the universe: rnea ignores forces on it
        self._fext_local = np.zeros((model.njoints, 6))  # row 0: the universe, ignored by rnea
        self._wrench_ids = [model.getJointId(WRENCH_JOINTS[k][0]) for k in THREE_ACTUATOR_JOINTS]
        self._wrench_signs = np.array([[[WRENCH_JOINTS[k][1]]] for k in THREE_ACTUATOR_JOINTS])
        n_wrench = len(THREE_ACTUATOR_JOINTS)
        self._local = np.zeros((n_wrench, 2, 3))  # data.f rows (F, T) of each reported joint
        self._rotT = np.zeros((n_wrench, 3, 3))  # and the transpose of its rotation to frame 0
        self.open_tree_torque = np.zeros(model.nv)
        self._load_local = np.zeros(6)  # the robot's wrench on the radius, frame 7 about J_B
        self._loop_maps = [
            _loop_wrench_coefficients(model, c, self._wrench_ids, self._wrench_signs) for c in limb.closures
        ]

    @property
    def constraint_jacobian(self) -> np.ndarray:
        """Relative-twist Jacobian of the two loop closures (12, nq) at the last update."""
        return self.closure.twist_jacobian

    def update(
        self,
        q: np.ndarray,
        Fd_N: np.ndarray,
        Td7_Nm: np.ndarray,
        velocity: np.ndarray | None = None,
        acceleration: np.ndarray | None = None,
    ) -> None:
        """Evaluate the closure Jacobian and the open tree's joint efforts at q.

        ``Fd_N`` is the robot force on the wrist J_E in frame 0 (N); ``Td7_Nm`` its
        torque in frame-7 components (N·m). ``velocity`` and ``acceleration`` (nv,
        Pinocchio's order; rad/s, m/s and rad/s², m/s²) default to zero: statics.
        ``open_tree_torque`` (nq) is then ``rnea(q, v, a, f_load)``: what the joints
        would carry with both loops cut. :meth:`joint_wrenches` uses the same v and a.
        """
        model, data = self.limb.model, self.limb.data
        self.closure.twist_jacobian_at(q)
        self._apply_robot_load(Fd_N, Td7_Nm)
        self._v = self._zero if velocity is None else np.asarray(velocity, float)
        self._a = self._zero if acceleration is None else np.asarray(acceleration, float)
        self.open_tree_torque[:] = pin.rnea(model, data, q, self._v, self._a, self.fext)

    def _apply_robot_load(self, Fd_N: np.ndarray, Td7_Nm: np.ndarray) -> None:
        """Make the robot's load on the radius the only external force, at the placements in ``data``."""
        f7 = self.limb.data.oMi[self.radius_joint].rotation.T @ Fd_N
        self._load_local[:3] = f7
        self._load_local[3:] = Td7_Nm + cross(self.r7_BE, f7)
        fext = self.fext
        for i in self._loaded:
            fext[i].vector = self._zero6
        fext[self.radius_joint].vector = self._load_local

    def joint_wrenches(self, q: np.ndarray, lam: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Run ``rnea`` with the robot load and loop wrenches ``lam`` (12); fill ``out`` (5, 6).

        The load, velocity and acceleration are those of the last :meth:`update`.
        Returns the joint efforts tau (nq). ``out[k]`` is (F, T) of
        :data:`limbmodel.physics.results.THREE_ACTUATOR_JOINTS`[k] in frame 0, N and N·m.
        """
        model, data = self.limb.model, self.limb.data
        f = self._fext_local
        f[:] = 0.0
        f[self.radius_joint] = self._load_local
        for rows, cd, j1, d1, j2, d2 in self._closure_maps:
            lam_k = lam[rows]
            # J_c^T lam: frame c2 receives lam carried from c1 to c2, frame c1 receives -lam.
            f2 = cd.c1Mc2.action.T @ lam_k
            f[j2] += f2 if d2 is None else d2 @ f2
            if j1 > 0:
                f[j1] -= lam_k if d1 is None else d1 @ lam_k
        fext = self.fext
        for i in self._loaded:
            fext[i].vector = f[i]  # in place: fext[i] is a reference into the vector
        tau = pin.rnea(model, data, q, self._v, self._a, fext)
        self._frame0_wrenches(out)
        return tau

    def _frame0_wrenches(self, out: np.ndarray) -> None:
        """Fill ``out`` (5, 6) from the last ``rnea``'s ``data.f``: each joint's (F, T) in frame 0, with its sign."""
        forces, placements = self.limb.data.f, self.limb.data.oMi
        local, rot_t = self._local, self._rotT
        for k, jid in enumerate(self._wrench_ids):
            local[k] = forces[jid].vector.reshape(2, 3)
            rot_t[k] = placements[jid].rotation.T
        # (F, T) rows of each local wrench, rotated to frame 0 (rows @ R^T), with the joint's sign.
        np.multiply(np.matmul(local, rot_t), self._wrench_signs, out=out.reshape(-1, 2, 3))

    def open_tree_wrenches(
        self,
        q: np.ndarray,
        Fd_N: np.ndarray,
        Td7_Nm: np.ndarray,
        out: np.ndarray,
        velocity: np.ndarray | None = None,
        acceleration: np.ndarray | None = None,
    ) -> np.ndarray:
        """Joint wrenches (5, 6) of the cut tree, both loops carrying nothing, into ``out``; returns tau (nv).

        ``rnea(q, v, a)`` with the robot load (as in :meth:`update`) and no loop wrench: gravity,
        the load and, with joint ``velocity``/``acceleration`` (nv, Pinocchio order; None = 0),
        the bones' inertial wrenches. ``out`` rows as in :meth:`joint_wrenches`. Leaves ``data``
        at q, ready for :meth:`loop_wrench_map`.
        """
        model, data = self.limb.model, self.limb.data
        pin.forwardKinematics(model, data, q)
        self._apply_robot_load(Fd_N, Td7_Nm)
        v = self._zero if velocity is None else velocity
        a = self._zero if acceleration is None else acceleration
        tau = pin.rnea(model, data, q, v, a, self.fext)
        self._frame0_wrenches(out)
        return tau

    def loop_wrench_map(self, k: int, out: np.ndarray) -> np.ndarray:
        """How closure k's wrench enters the joint wrenches: fill and return ``out`` (5, 6, 6).

        ``lam0`` is closure k's wrench of :meth:`joint_wrenches` (the one cut frame c2's body
        receives; c1's body receives −lam0) in frame-0 components, torque about c1's origin. Then
        ``joint_wrenches(q, lam) = open_tree_wrenches + out @ lam0`` with lam_k = (R_0c1ᵀ F, R_0c1ᵀ T):
        ``rnea`` carries an external wrench down to every joint that supports its body, here a
        rigid shift from c1's origin to each joint centre. Uses the placements in ``data``
        (call after :meth:`open_tree_wrenches` or :meth:`joint_wrenches` at the same q).
        """
        placements = self.limb.data.oMi
        cm, identity, rows, ids, coef = self._loop_maps[k]
        origin = placements[cm.joint1_id].act(cm.joint1_placement.translation)  # c1's origin, frame 0
        arm = np.array([origin - placements[jid].translation for jid in ids])  # joints the wrench reaches
        out[:] = identity
        out[rows[:, None], 3 + _SKEW_ROWS, _SKEW_COLS] = (coef * _SKEW_SIGNS) * arm[:, _SKEW_COMPONENTS]
        return out


# [d]× (T' = T + d × F) entry by entry: rows, columns, the component of d and its sign.
_SKEW_ROWS = np.array([0, 0, 1, 1, 2, 2])
_SKEW_COLS = np.array([1, 2, 0, 2, 0, 1])
_SKEW_COMPONENTS = np.array([2, 1, 2, 0, 1, 0])
_SKEW_SIGNS = np.array([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0])


def _loop_wrench_coefficients(model: pin.Model, closure, wrench_ids: list[int], wrench_signs: np.ndarray):
    """(constraint model, identity blocks, reached rows, their joints, their coef) for ``loop_wrench_map``.

    ``data.f`` of a joint carries minus every external wrench on its subtree, so reported
    wrench k gets ``-sign_k`` times (+1 if c2's body is in its subtree) − (1 if c1's body is);
    a side on the universe (joint 0) reaches no joint.
    """
    cm = closure.model
    coef = np.zeros(len(wrench_ids))
    for k, jid in enumerate(wrench_ids):
        subtree = set(model.subtrees[jid])
        carried = (cm.joint2_id in subtree and cm.joint2_id > 0) - (cm.joint1_id in subtree and cm.joint1_id > 0)
        coef[k] = -float(wrench_signs[k, 0, 0]) * carried
    rows = np.flatnonzero(coef)
    identity = coef[:, None, None] * np.eye(6)  # the map's force and torque blocks; its [arm]× blocks vary
    return cm, identity, rows, [wrench_ids[r] for r in rows], coef[rows, None]


def characteristic_length_m(limb: LimbModel) -> float:
    """The limb's characteristic length L (m): the humerus length |³r_AB|, from J_A to J_B."""
    return float(np.linalg.norm(limb.params.r3_AB))


class ThreeActuatorSolver:
    """Three-actuator force analysis: 3 actuated coordinates, the other 12 frictionless.

    ``actuators`` may be any 3 of :data:`limbmodel.model.limb.COORDINATES`. The loop
    wrenches solve ``J_fᵀ λ = τ_f``, with ``J_f`` (12×12) the closure Jacobian's
    frictionless columns. A frame is singular where the actuated set cannot hold the
    mechanism: ``J_f`` is (nearly) rank-deficient.

    The singularity measure, ``cond``, is dimensionless: the 1-norm condition number of
    ``(D_r J_f D_c)ᵀ``, where ``D_r`` divides the 6 translational constraint rows by the
    characteristic length L (:func:`characteristic_length_m`, the humerus length) and
    ``D_c`` multiplies the prismatic coordinates' columns (hD, r1x, r1y) by L: every
    entry of the scaled matrix is a pure number, so ``cond`` is the same in any length
    unit. It is ``J_f``'s condition number when lengths are measured in humerus lengths;
    L = |³r_AB| nearly minimizes its median over the demo trial (≈ 370). ``cond_si``,
    the same number without scaling (metres and radians mixed), is kept as a diagnostic.
    A frame is singular when ``cond`` exceeds ``singular_cond``, when ``J_f`` is exactly
    singular, or when ``cond`` reaches :data:`WORKING_PRECISION_COND`.
    """

    def __init__(
        self,
        limb: LimbModel,
        actuators: Sequence[str] = DEFAULT_ACTUATORS,
        singular_cond: float = DEFAULT_SINGULAR_COND,
    ):
        self.limb = limb
        self.actuators = validate_coordinate_set(actuators, "actuators")
        check_singular_cond(singular_cond)
        self.singular_cond = float(singular_cond)
        self.statics = Statics(limb)
        self.act_idx = limb.indices(self.actuators)
        self.free_idx = limb.other_indices(self.actuators)
        self.length_m = characteristic_length_m(limb)
        # D_r J_f D_c = J_f ∘ scale: rows (linear, angular) × 2 closures, columns the free coordinates in q's order.
        translational_row = np.tile(np.repeat([True, False], 3), 2)
        prismatic = np.isin(self.free_idx, limb.indices(sorted(TRANSLATIONS)))
        self._scale = np.outer(
            np.where(translational_row, 1.0 / self.length_m, 1.0), np.where(prismatic, self.length_m, 1.0)
        )

    def solve(
        self,
        q: np.ndarray,
        Fd_N: np.ndarray,
        Td7_Nm: np.ndarray,
        wrenches: np.ndarray,
        velocity: np.ndarray | None = None,
        acceleration: np.ndarray | None = None,
        generalized_force: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Solve one frame; fill ``wrenches`` (5, 6). Return (efforts (3,), lambda (12,), cond, cond_si).

        ``velocity``, ``acceleration`` (nv, Pinocchio's order) default to zero (statics).
        ``generalized_force`` (nv, N·m or N; None = 0) is what each frictionless joint carries
        along its axis instead of 0, e.g. viscous damping −b q̇: its free rows are subtracted
        from the right-hand side, so ``tau_free = generalized_force_free``.
        ``cond`` is the dimensionless singularity measure, ``cond_si`` the unscaled one; both
        are inf, with NaN efforts, loop wrenches and ``wrenches``, where ``J_f`` is exactly singular.
        """
        st = self.statics
        st.update(q, Fd_N, Td7_Nm, velocity, acceleration)
        rhs = st.open_tree_torque
        jf = st.constraint_jacobian[:, self.free_idx]
        lu = LU(jf, transpose=True)
        if lu.singular:  # exactly singular: no loop wrenches hold the mechanism
            wrenches[:] = np.nan
            return np.full(3, np.nan), np.full(12, np.nan), np.inf, np.inf
        cond_si, cond = lu.cond_scaled(self._scale)
        rhs_free = rhs[self.free_idx]
        if generalized_force is not None:
            rhs_free = rhs_free - generalized_force[self.free_idx]
        lam = lu.solve(rhs_free)
        tau = st.joint_wrenches(q, lam, wrenches)
        return tau[self.act_idx], lam, cond, cond_si


def three_actuator(
    limb: LimbModel,
    motion: Motion,
    Fd_N: np.ndarray,
    Td7_Nm: np.ndarray,
    actuators: Sequence[str] = DEFAULT_ACTUATORS,
    load_scale: float = 1.0,
    singular_cond: float = DEFAULT_SINGULAR_COND,
    progress: Callable[[int, int], None] | None = None,
    velocities: np.ndarray | None = None,
    accelerations: np.ndarray | None = None,
    generalized_forces: np.ndarray | None = None,
) -> ThreeActuatorResult:
    """Three-actuator analysis of a solved motion; ``limb`` itself is not changed.

    ``Fd_N`` (N, 3) is the robot force on the wrist in frame 0 (N), ``Td7_Nm`` (N, 3)
    its torque in frame-7 components (N·m); both are multiplied by ``load_scale``
    (gravity is not). ``velocities`` and ``accelerations`` (N, nv; Pinocchio's order,
    rad/s or m/s and rad/s² or m/s²) make the analysis dynamic (Newton–Euler); None is
    statics. ``generalized_forces`` (N, nv; N·m or N; None = 0) replaces the frictionless
    conditions' zero, e.g. viscous damping −b q̇ (:func:`limbmodel.physics.damping.damping_torque`);
    on the actuated coordinates it is ignored, so ``efforts`` are the joints' total generalized
    forces there (a damped actuator's own share is effort + b q̇). Singular frames get status
    'singular' and NaN wrenches; frames whose numbers are not finite, 'non_finite'.
    """
    check_load_scale(load_scale)
    solver = ThreeActuatorSolver(limb.at_r1z(motion.r1z_m), actuators, singular_cond)
    n = len(motion)
    v = check_rates(velocities, n, solver.limb.model.nv, "velocities")
    a = check_rates(accelerations, n, solver.limb.model.nv, "accelerations")
    g = check_rates(generalized_forces, n, solver.limb.model.nv, "generalized_forces")
    values = np.full((n, len(THREE_ACTUATOR_JOINTS), 6), np.nan)  # each frame filled in place
    efforts = np.full((n, 3), np.nan)
    cond = np.full(n, np.nan)
    cond_si = np.full(n, np.nan)
    status = np.array(motion.status, dtype=object)
    Fd = load_scale * np.asarray(Fd_N, float)
    Td = load_scale * np.asarray(Td7_Nm, float)
    for k in range(n):
        if status[k] == Status.OK:
            vk = None if v is None else v[k]
            ak = None if a is None else a[k]
            gk = None if g is None else g[k]
            efforts[k], _, cond[k], cond_si[k] = solver.solve(motion.q[k], Fd[k], Td[k], values[k], vk, ak, gk)
            if not (np.isfinite(values[k]).all() and np.isfinite(efforts[k]).all()):
                status[k] = Status.NON_FINITE
        if progress is not None:
            progress(k + 1, n)
    # inf (exactly singular) is flagged even with singular_cond = inf; NaN (frame not solved) compares False.
    singular = (cond > solver.singular_cond) | (cond >= WORKING_PRECISION_COND)
    status[singular] = Status.SINGULAR
    bad = status != Status.OK
    values[bad] = np.nan
    efforts[bad] = np.nan
    return ThreeActuatorResult(
        t_s=motion.t_s.copy(),
        wrenches=JointWrenches.from_array(values, THREE_ACTUATOR_JOINTS),
        actuators=solver.actuators,
        efforts=efforts,
        cond=cond,
        cond_si=cond_si,
        singular=singular,
        status=status.astype(str),
        load_scale=float(load_scale),
        singular_cond=solver.singular_cond,
    )


def check_rates(rates: np.ndarray | None, n: int, nv: int, name: str) -> np.ndarray | None:
    """Reject per-frame joint velocities or accelerations that are not an (N, nv) array; None passes."""
    if rates is None:
        return None
    x = np.asarray(rates, dtype=float)
    if x.shape != (n, nv):
        raise InvalidParameterError(
            f"{name} must be an (N, nv) = ({n}, {nv}) array in Pinocchio's velocity order, got shape {x.shape}"
        )
    return x


def check_singular_cond(singular_cond: float) -> None:
    """Reject a singularity threshold that is not a number > 1 (a condition number is at least 1)."""
    if not singular_cond > 1:
        raise InvalidParameterError(
            f"singular_cond must be a (dimensionless) condition number > 1, got {singular_cond}"
        )


def check_load_scale(load_scale: float) -> None:
    """Reject a load scale that is not a finite, non-negative number."""
    if not (np.isfinite(load_scale) and load_scale >= 0):
        raise InvalidParameterError(f"load scale must be a finite number >= 0, got {load_scale}")
