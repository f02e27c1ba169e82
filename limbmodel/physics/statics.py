"""Quasi-static equilibrium with loop-closure forces, in Pinocchio.

Equilibrium of the cut tree reads ``tau = g(q) - J_load^T w_load - J_c^T lambda``
(``rnea`` at zero velocity with the loads as external forces), where ``J_c`` is
the relative-twist Jacobian of the two loop closures and ``lambda`` (12) their
constraint wrenches. In the three-actuator analysis, ``tau = 0`` on the 12
frictionless coordinates fixes ``lambda``; ``rnea``'s ``data.f`` then carries every
joint wrench, converted here to frame 0 about each joint centre (docs/conventions.md, "Joint wrenches and signs").
Given joint velocities and accelerations, ``rnea(q, v, a, f_ext)`` adds each body's
inertial wrench and the same equations are Newton–Euler's (docs/conventions.md, "Rates").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from limbmodel.errors import InvalidParameterError, ShapeError
from limbmodel.model.kernel import kernel_array, kernel_module
from limbmodel.model.limb import LimbModel
from limbmodel.names import DEFAULT_ACTUATORS, THREE_ACTUATOR_JOINTS, TRANSLATIONS
from limbmodel.names import DEFAULT_SINGULAR_COND as DEFAULT_SINGULAR_COND
from limbmodel.physics.kinematics import Motion, SolverSettings, closure_digest, validate_coordinate_set
from limbmodel.physics.results import JointWrenches, ThreeActuatorResult, flag_non_finite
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
    """Equilibrium terms of the limb's cut tree, from the compiled kernel's Pinocchio pass.

    :meth:`open_tree` runs, per frame, forward kinematics (and the closures' relative-twist
    Jacobian) and ``rnea(q, v, a, f_load)`` with the robot's load on the radius, in the kernel
    (``cpp/open_tree.hpp``); the loop wrenches enter linearly (:meth:`loop_wrench_maps`).
    """

    def __init__(self, limb: LimbModel):
        self.limb = limb
        model = limb.model
        self.radius_joint = model.getJointId(RADIUS_JOINT)
        self.r7_BE = np.asarray(limb.params.r7_BE, dtype=float)
        self._wrench_ids = [model.getJointId(WRENCH_JOINTS[k][0]) for k in THREE_ACTUATOR_JOINTS]
        self._wrench_signs = np.array([[[WRENCH_JOINTS[k][1]]] for k in THREE_ACTUATOR_JOINTS])
        self._loop_maps = [
            _loop_wrench_coefficients(model, c, self._wrench_ids, self._wrench_signs) for c in limb.closures
        ]
        # Joints whose placements a frame's pass reads: the reported joints, then each closure's c1 side.
        self._placement_ids = list(self._wrench_ids)
        for c in limb.closures:
            if c.model.joint1_id not in (0, *self._placement_ids):  # joint 0, the universe, is not moved
                self._placement_ids.append(c.model.joint1_id)
        self._placements: np.ndarray | None = None  # of the last open_tree_wrenches frame

    def _rotate_to_frame0(self, local: np.ndarray, placements: np.ndarray, out: np.ndarray) -> None:
        """Joint wrenches (n, 5, 6) in frame 0, with each joint's sign, from ``local`` (n, 5, 6) data.f rows."""
        n, n_wrench = len(local), len(self._wrench_ids)
        rot_t = placements[:, :n_wrench, :3, :3].transpose(0, 1, 3, 2)
        # (F, T) rows of each local wrench, rotated to frame 0 (rows @ R^T), with the joint's sign.
        rotated = np.matmul(local.reshape(n, n_wrench, 2, 3), rot_t)
        np.multiply(rotated, self._wrench_signs, out=out.reshape(n, -1, 2, 3))

    def open_tree_wrenches(
        self,
        q: np.ndarray,
        Fd_N: np.ndarray,
        Td7_Nm: np.ndarray,
        out: np.ndarray,
        velocity: np.ndarray | None = None,
        acceleration: np.ndarray | None = None,
    ) -> np.ndarray:
        """Joint wrenches (5, 6) of the cut tree at one frame, both loops carrying nothing, into ``out``; returns
        tau (nv).

        ``rnea(q, v, a)`` with the robot load and no loop wrench: gravity, the load (``Fd_N`` in
        frame 0, N; ``Td7_Nm`` in frame-7 components, N·m) and, with joint ``velocity``/``acceleration``
        (nv, Pinocchio order; None = 0), the bones' inertial wrenches. ``out[k]`` is (F, T) of
        :data:`limbmodel.names.THREE_ACTUATOR_JOINTS`[k] in frame 0, N and N·m. The frame's placements
        are kept for :meth:`loop_wrench_map`.
        """
        nq, nv = self.limb.nq, self.limb.model.nv
        check_out(out, "out", (len(self._wrench_ids), 6))
        terms = self.open_tree(*one_frame(q, Fd_N, Td7_Nm, velocity, acceleration, nq=nq, nv=nv))
        out[:] = terms.wrenches[0]
        self._placements = terms.placements
        return terms.torque[0]

    def open_tree(
        self,
        q: np.ndarray,
        Fd_N: np.ndarray,
        Td7_Nm: np.ndarray,
        velocities: np.ndarray | None = None,
        accelerations: np.ndarray | None = None,
        frames: np.ndarray | None = None,
        with_jacobian: bool = False,
        progress: Callable[[int, int], None] | None = None,
    ) -> OpenTree:
        """The cut tree of every frame, from one Pinocchio pass per frame in the kernel: :class:`OpenTree`.

        q (n, nq), ``Fd_N`` (n, 3) the robot force on the wrist in frame 0 (N), ``Td7_Nm`` (n, 3) its
        torque in frame-7 components (N·m), optional rates (n, nv; None = 0). Only the frames in the
        boolean mask ``frames`` (default all) are evaluated; the others are NaN. ``with_jacobian`` also
        keeps the closures' relative-twist Jacobian. ``progress(n, n)`` is called when done.
        """
        q = kernel_array(q, "q", ("N", self.limb.nq))
        n, nv = len(q), self.limb.model.nv

        def per_frame(x, name, width, dtype=float):
            note = "one row per frame of q" if width else "one per frame of q"
            return None if x is None else kernel_array(x, name, (n, width) if width else (n,), dtype, note)

        torque, local, placements, jacobian = kernel_module().open_tree(
            self.limb.kernel, self.radius_joint, self.r7_BE, self._wrench_ids, self._placement_ids, q,
            per_frame(Fd_N, "Fd_N", 3), per_frame(Td7_Nm, "Td7_Nm", 3), per_frame(velocities, "velocities", nv),
            per_frame(accelerations, "accelerations", nv), per_frame(frames, "frames", 0, bool), with_jacobian,
        )  # fmt: skip
        if progress is not None:
            progress(n, n)
        wrenches = np.empty_like(local)
        self._rotate_to_frame0(local, placements, wrenches)
        evaluated = np.ones(n, dtype=bool) if frames is None else np.array(frames, dtype=bool)
        return OpenTree(torque, wrenches, placements, evaluated, jacobian)

    def loop_wrench_map(self, k: int, out: np.ndarray) -> np.ndarray:
        """How closure k's wrench enters the joint wrenches: fill and return ``out`` (5, 6, 6).

        ``lam0`` is closure k's wrench (the one cut frame c2's body receives; c1's body receives
        −lam0) in frame-0 components, torque about c1's origin. Then the joint wrenches with loop
        wrenches lam are ``open_tree_wrenches + out @ lam0`` with lam_k = (R_0c1ᵀ F, R_0c1ᵀ T):
        ``rnea`` carries an external wrench down to every joint that supports its body, here a
        rigid shift from c1's origin to each joint centre. Uses the placements of the last
        :meth:`open_tree_wrenches` frame.
        """
        if self._placements is None:
            raise InvalidParameterError("loop_wrench_map needs the placements of an open_tree_wrenches call first")
        out[:] = self.loop_wrench_maps(k, self._placements)[0]
        return out

    def loop_wrench_maps(self, k: int, placements: np.ndarray) -> np.ndarray:
        """:meth:`loop_wrench_map` of n frames (n, 5, 6, 6), from their ``OpenTree.placements`` (n, m, 4, 4)."""
        cm, identity, rows, ids, coef = self._loop_maps[k]
        origin = self._c1_placements(k, placements)[:, :3, 3]  # c1's origin, frame 0 (n, 3)
        # the arm from each joint the wrench reaches to c1's origin (n, reached, 3)
        arm = origin[:, None, :] - placements[:, [self._placement_ids.index(j) for j in ids]][..., :3, 3]
        out = np.repeat(identity[None], len(placements), axis=0)
        out[:, rows[:, None], 3 + _SKEW_ROWS, _SKEW_COLS] = (coef * _SKEW_SIGNS) * arm[:, :, _SKEW_COMPONENTS]
        return out

    def _c1_placements(self, k: int, placements: np.ndarray) -> np.ndarray:
        """Placement (n, 4, 4) in frame 0 of closure k's cut frame c1, from ``OpenTree.placements``."""
        cm = self._loop_maps[k][0]
        local = cm.joint1_placement.homogeneous
        if cm.joint1_id == 0:
            return np.broadcast_to(local, (len(placements), 4, 4))
        return placements[:, self._placement_ids.index(cm.joint1_id)] @ local

    def loop_wrenches_frame0(self, placements: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """Each closure's wrench ``lam`` (n, 12; cut frame c1's components) in frame 0: lam0 (n, 12)."""
        out = np.empty_like(lam)
        for k in range(len(self._loop_maps)):
            rot = self._c1_placements(k, placements)[:, :3, :3]
            out[:, 6 * k : 6 * k + 6] = np.matmul(rot[:, None], lam[:, 6 * k : 6 * k + 6].reshape(-1, 2, 3, 1)).reshape(
                -1, 6
            )
        return out


@dataclass(frozen=True)
class OpenTree:
    """The cut tree (both loops carrying nothing) of n frames, from :meth:`Statics.open_tree`.

    ``torque`` (n, nv): ``rnea(q, v, a, f_load)``, N·m or N; ``wrenches`` (n, 5, 6): the reported
    joints' (F, T) in frame 0 (N, N·m), rows as :data:`~limbmodel.names.THREE_ACTUATOR_JOINTS`; ``placements``
    (n, m, 4, 4): the homogeneous placements (frame 0, m) of ``Statics._placement_ids``;
    ``evaluated`` (n,) marks the frames evaluated (the others are NaN); ``jacobian`` (n, 12, nq):
    the closures' relative-twist Jacobian, or None.
    """

    torque: np.ndarray
    wrenches: np.ndarray
    placements: np.ndarray
    evaluated: np.ndarray
    jacobian: np.ndarray | None = None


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
        self._act, self._free = tuple(self.act_idx.tolist()), tuple(self.free_idx.tolist())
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
        nq, nv = self.limb.nq, self.limb.model.nv
        check_out(wrenches, "wrenches", (len(THREE_ACTUATOR_JOINTS), 6))
        q1, f1, t1, v1, a1 = one_frame(q, Fd_N, Td7_Nm, velocity, acceleration, nq=nq, nv=nv)
        tree = self.statics.open_tree(q1, f1, t1, v1, a1, None, True)
        g = None if generalized_force is None else kernel_array(generalized_force, "generalized_force", (nv,))[None]
        efforts, lam, cond, cond_si, w = self.solve_frames(tree, g)
        wrenches[:] = w[0]
        return efforts[0], lam[0], float(cond[0]), float(cond_si[0])

    def solve_frames(
        self, tree: OpenTree, generalized_forces: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Solve n frames at once from their :meth:`Statics.open_tree` (with the Jacobian).

        Returns efforts (n, 3), lambda (n, 12), cond (n,), cond_si (n,) and the joint wrenches
        (n, 5, 6) as :meth:`solve`; a frame not evaluated (NaN) stays NaN.
        """
        n, nv = len(tree.torque), self.limb.model.nv
        g = None if generalized_forces is None else kernel_array(generalized_forces, "generalized_forces", (n, nv))
        efforts, lam, cond, cond_si = kernel_module().loop_wrenches(
            tree.jacobian, tree.torque, g, self._free, self._act, self._scale
        )  # J_fᵀ λ = τ_f and the actuators' efforts τ_a − J_aᵀ λ, frame by frame (cpp/three_actuator.hpp)
        # the joint wrenches are linear in λ: the cut tree's plus each loop's, carried to the joints (rigidly)
        lam0 = self.statics.loop_wrenches_frame0(tree.placements, lam)
        wrenches = tree.wrenches.copy()
        for k in range(len(self.limb.closures)):
            maps = self.statics.loop_wrench_maps(k, tree.placements)  # (n, 5, 6, 6)
            wrenches += np.matmul(maps, lam0[:, None, 6 * k : 6 * k + 6, None])[..., 0]
        return efforts, lam, cond, cond_si, wrenches


class ForceAnalysisRun:
    """Base of the force analyses fed chunk by chunk with the cut tree of their frames.

    Holds what every force analysis of a solved ``motion`` needs: the robot load times ``load_scale``
    (:attr:`Fd_N`, frame 0, N; :attr:`Td7_Nm`, frame-7 components, N·m), the joint rates (N, nv or None)
    and the frames to evaluate (:attr:`frames`: those the displacement analysis solved). Subclasses
    have a :class:`Statics` (``statics``) and implement :meth:`add` and :meth:`result`; feed
    :meth:`add` each chunk's :meth:`cut_tree` in order. Two analyses of the same motion, loads and rates
    may share one chunk's tree, as :func:`limbmodel.pipeline.analyze` does.
    """

    statics: Statics

    def __init__(
        self,
        motion: Motion,
        Fd_N: np.ndarray,
        Td7_Nm: np.ndarray,
        load_scale: float,
        nv: int,
        velocities: np.ndarray | None,
        accelerations: np.ndarray | None,
    ):
        check_load_scale(load_scale)
        n = len(motion)
        self.motion, self.load_scale = motion, float(load_scale)
        self.velocities = check_rates(velocities, n, nv, "velocities")
        self.accelerations = check_rates(accelerations, n, nv, "accelerations")
        self.status = np.array(motion.status, dtype=object)
        """Each frame's status so far (the motion's, then the analysis's)."""
        self.frames = self.status == Status.OK
        note = "one row per frame of the motion"
        self.Fd_N = load_scale * kernel_array(Fd_N, "Fd_N", (n, 3), note=note)
        self.Td7_Nm = load_scale * kernel_array(Td7_Nm, "Td7_Nm", (n, 3), note=note)

    def cut_tree(
        self, rows: slice, progress: Callable[[int, int], None] | None = None, with_jacobian: bool = True
    ) -> OpenTree:
        """The cut tree of the frames ``rows`` (:meth:`Statics.open_tree`), with the loops' Jacobian by default."""
        v = None if self.velocities is None else self.velocities[rows]
        a = None if self.accelerations is None else self.accelerations[rows]
        with np.errstate(all="ignore"):  # an absurd load is that frame's non_finite status, not a warning
            return self.statics.open_tree(
                self.motion.q[rows],
                self.Fd_N[rows],
                self.Td7_Nm[rows],
                v,
                a,
                self.frames[rows],
                with_jacobian,
                progress,
            )

    def add(self, rows: slice, tree: OpenTree) -> None:
        """Solve the frames ``rows`` from their cut tree."""
        raise NotImplementedError

    def result(self):
        """The analysis of every frame added, with each frame's status."""
        raise NotImplementedError


class ThreeActuatorRun(ForceAnalysisRun):
    """A three-actuator analysis of a solved motion, fed chunk by chunk (see :class:`ForceAnalysisRun`).

    The arguments are :func:`three_actuator`'s; the trees must carry the Jacobian.
    """

    def __init__(
        self,
        limb: LimbModel,
        motion: Motion,
        Fd_N: np.ndarray,
        Td7_Nm: np.ndarray,
        actuators: Sequence[str] = DEFAULT_ACTUATORS,
        load_scale: float = 1.0,
        singular_cond: float = DEFAULT_SINGULAR_COND,
        velocities: np.ndarray | None = None,
        accelerations: np.ndarray | None = None,
        generalized_forces: np.ndarray | None = None,
    ):
        self.solver = ThreeActuatorSolver(limb.at_r1z(motion.r1z_m), actuators, singular_cond)
        self.statics = self.solver.statics
        nv = self.solver.limb.model.nv
        super().__init__(motion, Fd_N, Td7_Nm, load_scale, nv, velocities, accelerations)
        n = len(motion)
        self._g = check_rates(generalized_forces, n, nv, "generalized_forces")
        self._values = np.full((n, len(THREE_ACTUATOR_JOINTS), 6), np.nan)
        self._efforts, self._cond, self._cond_si = np.full((n, 3), np.nan), np.full(n, np.nan), np.full(n, np.nan)

    def add(self, rows: slice, tree: OpenTree) -> None:
        """Solve the frames ``rows`` from their cut tree (with the Jacobian)."""
        g = None if self._g is None else self._g[rows]
        with np.errstate(all="ignore"):  # an absurd load is that frame's non_finite status, not a warning
            out = self.solver.solve_frames(tree, g)
        self._efforts[rows], _, self._cond[rows], self._cond_si[rows], self._values[rows] = out

    def result(self) -> ThreeActuatorResult:
        """The analysis of every frame added, with each frame's status."""
        values, efforts, cond, status = self._values, self._efforts, self._cond, self.status
        flag_non_finite(status, values, efforts, cond, self._cond_si)  # every number of an ok frame is finite
        # inf (exactly singular) is flagged even with singular_cond = inf; NaN (frame not solved) compares False.
        singular = (cond > self.solver.singular_cond) | (cond >= WORKING_PRECISION_COND)
        status[singular] = Status.SINGULAR
        bad = status != Status.OK
        values[bad] = np.nan
        efforts[bad] = np.nan
        return ThreeActuatorResult(
            t_s=self.motion.t_s.copy(),
            wrenches=JointWrenches.from_array(values, THREE_ACTUATOR_JOINTS),
            actuators=self.solver.actuators,
            efforts=efforts,
            cond=cond,
            cond_si=self._cond_si,
            singular=singular,
            status=status.astype(str),
            load_scale=self.load_scale,
            singular_cond=self.solver.singular_cond,
        )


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

    Singular frames get status ``singular`` and NaN wrenches; frames whose numbers are not finite,
    ``non_finite``; frames the displacement did not solve keep its status.
    The motion must close this limb's loops
    ([`check_motion_closes`][limbmodel.physics.statics.check_motion_closes]): frames that do not get
    ``no_convergence``, and a motion solved on another limb is refused.

    Parameters
    ----------
    limb
        The model the motion was solved on.
    motion
        The solved motion.
    Fd_N
        (N, 3) robot force on the wrist, frame 0, N; multiplied by ``load_scale``.
    Td7_Nm
        (N, 3) robot torque on the wrist in frame-7 components, N·m; multiplied by ``load_scale``.
    actuators
        The 3 actuated coordinates (default θ1, θ2, θ3).
    load_scale
        Factor k ≥ 0 on the robot load (gravity is not scaled).
    singular_cond
        Threshold on ``cond``, the dimensionless condition number, lengths in humerus lengths.
    progress
        ``progress(done, total)``, called after each chunk of frames.
    velocities, accelerations
        (N, nv) q̇ and q̈ in Pinocchio's order (rad/s or m/s, rad/s² or m/s²): the analysis becomes dynamic
        (Newton–Euler); None is statics.
    generalized_forces
        (N, nv) generalized forces (N·m or N; None = 0) replacing the frictionless conditions' zero, e.g. viscous
        damping −b q̇ ([`damping_torque`][limbmodel.physics.damping.damping_torque]). On the actuated coordinates it is
        ignored, so ``efforts`` are the joints' total generalized forces there (a damped actuator's own share is
        effort + b q̇).

    Returns
    -------
    ThreeActuatorResult
        Joint wrenches (frame 0, N and N·m), the actuators' efforts, ``cond``, ``singular`` and each frame's status.
    """
    motion = check_motion_closes(limb, motion)
    run = ThreeActuatorRun(
        limb, motion, Fd_N, Td7_Nm, actuators, load_scale, singular_cond, velocities, accelerations, generalized_forces
    )
    for rows, chunk_progress in frame_chunks(len(motion), progress):  # batched, in chunks: memory bounded
        run.add(rows, run.cut_tree(rows, chunk_progress))
    return run.result()


FRAMES_PER_CHUNK = 2048
"""Frames solved together by the batched analyses: large enough to amortize NumPy's per-call cost, small
enough that their working arrays (≈ 10 kB a frame) stay a few tens of MB whatever the trial's length."""


def as_one_frame(x: np.ndarray | None) -> np.ndarray | None:
    """One frame's array as a batch of one (1, ...) for the batched analyses; None stays None."""
    return None if x is None else np.asarray(x, float)[None]


def one_frame(q, Fd_N, Td7_Nm, velocity=None, acceleration=None, *, nq: int, nv: int) -> list[np.ndarray | None]:
    """One frame's q (nq,), Fd_N (3,), Td7_Nm (3,) and optional rates (nv,), checked, each as a batch of one."""
    shapes = {"q": (nq,), "Fd_N": (3,), "Td7_Nm": (3,), "velocity": (nv,), "acceleration": (nv,)}
    values = zip(shapes.items(), (q, Fd_N, Td7_Nm, velocity, acceleration), strict=True)
    return [None if x is None else kernel_array(x, name, shape)[None] for (name, shape), x in values]


def check_out(out: np.ndarray, name: str, shape: tuple[int, ...]) -> None:
    """Refuse an output array ``out`` that is not a float array of ``shape`` (it is filled in place)."""
    if not isinstance(out, np.ndarray) or out.shape != shape or out.dtype.kind != "f":
        got = f"shape {out.shape}, dtype {out.dtype}" if isinstance(out, np.ndarray) else type(out).__name__
        raise ShapeError(f"{name} must be a float array of shape {shape}, filled in place; got {got}")


def frame_chunks(n: int, progress: Callable[[int, int], None] | None = None):
    """(slice of frames, their progress callback or None) for each chunk of :data:`FRAMES_PER_CHUNK` of n frames.

    Each chunk's callback reports ``progress(done, n)`` over the whole trial.
    """
    for start in range(0, n, FRAMES_PER_CHUNK):
        call = None if progress is None else (lambda done, total, start=start: progress(start + done, n))
        yield slice(start, min(n, start + FRAMES_PER_CHUNK)), call


OPEN_MOTION_SHARE = 0.5
"""A motion whose loops are open (:func:`check_motion_closes`) on more than this share of its solved frames is
refused: it was solved on another limb."""


def check_motion_closes(limb: LimbModel, motion: Motion) -> Motion:
    """``motion`` as the force analyses may take it on ``limb``: its solved frames must close this limb's loops.

    Each 'ok' frame's closure residual is evaluated on ``limb`` at the motion's r1z. A frame is open when the
    residual (max-abs, m / rad; lengths divided by the limb length L of :func:`characteristic_length_m` when it
    exceeds 1, so that a limb given in mm is held to the same tolerance) exceeds both the displacement's
    tolerance (:class:`SolverSettings`, 1e-10) and twice the residual the motion itself records (a motion
    solved to a looser tolerance passes). Open frames
    get the status 'no_convergence' (their loops are not closed to the tolerance), so the analyses give them
    NaN. If more than :data:`OPEN_MOTION_SHARE` of the solved frames are open, the motion was solved on
    another geometry (other bone vectors, another subject, another r1z) and an InvalidParameterError says so.
    Costs one kernel evaluation per solved frame, unless the motion's :attr:`~Motion.closure_digest` shows it
    was solved on this geometry and its q is unchanged.
    """
    nq = limb.model.nq
    q = np.asarray(motion.q, dtype=float)
    if q.ndim != 2 or q.shape[1] != nq:
        raise InvalidParameterError(f"motion.q must be (N, nq) = (N, {nq}) for this limb, got shape {q.shape}")
    solved = np.flatnonzero(np.asarray(motion.status) == Status.OK)
    if solved.size == 0 or motion.closure_digest == closure_digest(limb.params, motion.r1z_m, q):
        return motion  # solved by solve_displacement on this geometry, q untouched: its residuals hold
    kernel = limb.at_r1z(motion.r1z_m).kernel
    per_length = np.tile(np.repeat([1.0 / max(1.0, characteristic_length_m(limb)), 1.0], 3), 2)
    residual = np.array([np.abs(kernel.closure_residual(q[i]) * per_length).max() for i in solved])
    recorded = np.nan_to_num(np.asarray(motion.closure_residual, dtype=float)[solved], nan=0.0)
    open_ = ~(residual <= np.maximum(SolverSettings().tolerance, 2.0 * recorded))  # NaN q is open too
    if not open_.any():
        return motion
    if open_.sum() > OPEN_MOTION_SHARE * solved.size:
        raise InvalidParameterError(
            f"the motion does not close this limb's loops: closure residual up to {np.nanmax(residual):.3g} "
            f"(m / rad) on {int(open_.sum())} of its {solved.size} solved frames, where it was solved to "
            f"{np.nanmax(recorded):.1e}; it was solved on another limb (other bone vectors or subject, or r1z "
            f"{motion.r1z_m * 1e3:g} mm); solve the displacement on this limb"
        )
    status = np.array(motion.status, dtype=object)
    status[solved[open_]] = Status.NO_CONVERGENCE
    return dataclasses.replace(motion, status=status.astype(str))


def check_rates(rates: np.ndarray | None, n: int, nv: int, name: str) -> np.ndarray | None:
    """Reject per-frame joint velocities or accelerations that are not an (N, nv) array; None passes."""
    if rates is None:
        return None
    return kernel_array(rates, name, (n, nv), note="N frames, nv coordinates in Pinocchio's velocity order")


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
