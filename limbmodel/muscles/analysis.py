"""The muscle-driven analysis of a solved motion: static optimization, then the joint contact wrenches.

:func:`muscle_driven` is the entry point (also ``limbmodel.muscle_driven``); :class:`MuscleDrivenRun`
is fed chunk by chunk with the cut tree of its frames, like the other force analyses
(:class:`limbmodel.physics.statics.ForceAnalysisRun`). The equations: :mod:`limbmodel.muscles.optimization`.

Joint contact wrenches. Given the activations and the loop wrench λ, each reported joint's wrench is the
cut tree's (gravity, robot load, inertia; ``rnea``) plus the loop wrench carried to the joint (the
three-actuator machinery, :meth:`~limbmodel.physics.statics.Statics.loop_wrench_maps`) plus the muscle
forces on the bones beyond the joint: a point of a muscle of tension F receives F (u_out − u_in) (the unit
vectors of the segments leaving and reaching it), and a joint's wrench takes minus the sum of those on
its subtree, about its centre. docs/muscles.md, "Joint contact forces".
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np

from limbmodel.errors import InvalidParameterError
from limbmodel.model.limb import LimbModel
from limbmodel.muscles.geometry import BONE_FRAMES, MuscleGeometry, PathGeometry
from limbmodel.muscles.muscleset import DEFAULT_SET, MuscleSet, default_muscles, read_muscles
from limbmodel.muscles.optimization import N_LOOP, MuscleQP, SOSettings
from limbmodel.muscles.registration import BONES
from limbmodel.muscles.results import MuscleDrivenResult
from limbmodel.names import COORDINATES, MULTI_ACTUATOR_JOINTS, THREE_ACTUATOR_JOINTS
from limbmodel.physics.kinematics import Motion
from limbmodel.physics.results import JointWrenches
from limbmodel.physics.statics import WRENCH_JOINTS, ForceAnalysisRun, OpenTree, Statics, frame_chunks
from limbmodel.status import Status

RADIOULNAR_LOOP = 1
"""Index of the radioulnar loop in :data:`limbmodel.model.limb.LOOP_CUTS` (loop 1, the robot plane, is free)."""


def as_muscle_set(muscles: MuscleSet | str | os.PathLike[str] | None) -> MuscleSet:
    """A muscle set from a MuscleSet, the path of a muscle set file, or None / ``"default"`` (the shipped set)."""
    if muscles is None or (isinstance(muscles, str) and muscles == DEFAULT_SET):
        return default_muscles()
    if isinstance(muscles, (str, os.PathLike)):
        return read_muscles(muscles)
    if not isinstance(muscles, MuscleSet):
        kind = type(muscles).__name__
        raise InvalidParameterError(f"muscles must be a MuscleSet or a muscle set file's path, got {kind}")
    return muscles


class MuscleProblem:
    """The structure shared by every frame: kept rows, reserves, the Hessian, subtrees for the contact wrenches."""

    def __init__(self, limb: LimbModel, muscles: MuscleSet, settings: SOSettings):
        self.limb, self.muscles, self.settings = limb, muscles, settings
        self.geometry = MuscleGeometry(limb, muscles)
        model = limb.model
        bone_joint = [0] + [model.frames[model.getFrameId(BONE_FRAMES[b])].parentJoint for b in BONES[1:]]
        supports = [set(model.supports[j].tolist()) - {0} for j in bone_joint]
        # a muscle spans joint j if j lies between two bones of its path (in one bone's support, not the other's)
        spanned: set[int] = set()
        for m in muscles:
            idx = [BONES.index(b) for b in m.bones]
            for i1, i2 in zip(idx[:-1], idx[1:], strict=True):
                spanned |= supports[i1] ^ supports[i2]
        cm = limb.closures[RADIOULNAR_LOOP].model
        loop = set(model.supports[cm.joint1_id].tolist()) ^ set(model.supports[cm.joint2_id].tolist())
        massive = {j for j in range(1, model.njoints) if any(model.inertias[k].mass > 0 for k in model.subtrees[j])}
        rows, reserves = [], []
        for c in COORDINATES:
            jid = model.getJointId(c)
            if jid in spanned or jid in loop or jid in massive:
                rows.append(limb.index(c))
                if jid not in spanned and jid not in loop:  # the loop's own joints are held by its wrench
                    reserves.append(c)
        self.rows = np.array(sorted(rows))
        """Coordinates (indices in v) whose equilibrium rows are kept: the others are zero in every frame."""
        self.reserve_coordinates = tuple(sorted(reserves, key=COORDINATES.index))
        self.reserve_index = limb.indices(self.reserve_coordinates)
        nm, nr = len(muscles), len(self.reserve_coordinates)
        self.nm, self.nr = nm, nr
        reserve_h = 2.0 * settings.reserve_weight / settings.reserve_optimal**2
        self.hessian_diagonal = np.concatenate([np.full(nm, 2.0), np.zeros(N_LOOP), np.full(nr, reserve_h)])
        self.max_forces_N = muscles.max_forces_N
        # for the contact wrenches: which bones lie beyond each reported joint, and its sign
        wrench_ids = [model.getJointId(WRENCH_JOINTS[k][0]) for k in THREE_ACTUATOR_JOINTS]
        self.wrench_signs = np.array([WRENCH_JOINTS[k][1] for k in THREE_ACTUATOR_JOINTS])
        bone_in = np.array(
            [[b > 0 and bone_joint[b] in model.subtrees[j] for b in range(len(BONES))] for j in wrench_ids]
        )
        self.point_in_subtree = bone_in[:, self.geometry.point_bones]  # (5, npts)

    def equations(self, tree: OpenTree, geo: PathGeometry) -> tuple[np.ndarray, np.ndarray]:
        """A (n, rows, nm + 6 + nr) and b (n, rows) of every frame (module docstring of ``optimization``)."""
        n, rows = len(tree.torque), self.rows
        j2 = tree.jacobian[:, 6 * RADIOULNAR_LOOP : 6 * RADIOULNAR_LOOP + 6, :]  # (n, 6, nv)
        A = np.zeros((n, len(rows), self.nm + N_LOOP + self.nr))
        A[:, :, : self.nm] = geo.moment_arms[:, :, rows].transpose(0, 2, 1) * self.max_forces_N
        A[:, :, self.nm : self.nm + N_LOOP] = j2[:, :, rows].transpose(0, 2, 1)
        for j, v in enumerate(self.reserve_index):
            A[:, np.flatnonzero(rows == v)[0], self.nm + N_LOOP + j] = 1.0
        return A, tree.torque[:, rows]

    def point_forces(self, geo: PathGeometry, forces_N: np.ndarray) -> np.ndarray:
        """The force (n, npts, 3) each path point receives from its muscle, N, frame 0."""
        g = self.geometry
        seg_force = forces_N[:, g.segment_muscle, None] * geo.directions  # (n, nseg, 3), F u_k
        out = np.zeros_like(geo.points_m)
        np.add.at(out, (slice(None), g.segment_from), seg_force)
        np.add.at(out, (slice(None), g.segment_to), -seg_force)
        return out

    def contact_wrenches(self, statics: Statics, tree: OpenTree, geo: PathGeometry, lam: np.ndarray, forces_N):
        """Joint wrenches (n, 5, 6) in frame 0 with the loop wrench λ (n, 6) and the muscle forces (n, nm)."""
        n = len(lam)
        full = np.zeros((n, 6 * len(self.limb.closures)))
        full[:, 6 * RADIOULNAR_LOOP : 6 * RADIOULNAR_LOOP + 6] = lam
        lam0 = statics.loop_wrenches_frame0(tree.placements, full)
        maps = statics.loop_wrench_maps(RADIOULNAR_LOOP, tree.placements)
        loop = lam0[:, None, 6 * RADIOULNAR_LOOP : 6 * RADIOULNAR_LOOP + 6, None]
        wrenches = tree.wrenches + np.matmul(maps, loop)[..., 0]
        f = self.point_forces(geo, forces_N)
        centres = tree.placements[:, : len(THREE_ACTUATOR_JOINTS), :3, 3]  # (n, 5, 3)
        arm = geo.points_m[:, None] - centres[:, :, None]  # (n, 5, npts, 3)
        inside = self.point_in_subtree[None, :, :, None]
        force = (f[:, None] * inside).sum(axis=2)
        torque = (np.cross(arm, f[:, None]) * inside).sum(axis=2)
        wrenches[..., :3] -= self.wrench_signs[None, :, None] * force
        wrenches[..., 3:] -= self.wrench_signs[None, :, None] * torque
        return wrenches


class MuscleDrivenRun(ForceAnalysisRun):
    """A muscle-driven analysis of a solved motion, fed chunk by chunk with cut trees that carry the Jacobian.

    The arguments are :func:`muscle_driven`'s. Chunks must be added in order (the warm start runs across them).
    """

    def __init__(
        self,
        limb: LimbModel,
        motion: Motion,
        Fd_N: np.ndarray,
        Td7_Nm: np.ndarray,
        muscles: MuscleSet | None = None,
        load_scale: float = 1.0,
        velocities: np.ndarray | None = None,
        accelerations: np.ndarray | None = None,
        settings: SOSettings | None = None,
    ):
        limb = limb.at_r1z(motion.r1z_m)
        muscles = as_muscle_set(muscles)
        super().__init__(motion, Fd_N, Td7_Nm, load_scale, limb.model.nv, velocities, accelerations)
        self.settings = settings or SOSettings()
        muscles = muscles.for_limb(limb.params)
        self.problem = MuscleProblem(limb, muscles, self.settings)
        self.statics = Statics(limb)
        p = self.problem
        self.qp = MuscleQP(p.hessian_diagonal, p.nm, len(p.rows), self.settings)
        n = len(motion)
        self._a, self._len = np.full((n, p.nm), np.nan), np.full((n, p.nm), np.nan)
        self._r, self._obj = np.full((n, p.nr), np.nan), np.full(n, np.nan)
        self._primal, self._dual = np.full(n, np.nan), np.full(n, np.nan)
        self._iter = np.zeros(n, dtype=int)
        self._w = np.full((n, len(THREE_ACTUATOR_JOINTS), 6), np.nan)
        self.lam = np.full((n, N_LOOP), np.nan)
        """The radioulnar loop's wrench λ of each frame (cut-frame components), for checks."""

    def add(self, rows: slice, tree: OpenTree) -> None:
        """Solve the frames ``rows`` from their cut tree (with the Jacobian)."""
        p, nm = self.problem, self.problem.nm
        frames = np.flatnonzero(self.frames[rows])
        if frames.size == 0:
            self.qp.reset()
            return
        q = self.motion.q[rows][frames]
        geo = p.geometry.evaluate(q)
        sub = OpenTree(
            tree.torque[frames], tree.wrenches[frames], tree.placements[frames], tree.evaluated[frames],
            tree.jacobian[frames],
        )  # fmt: skip
        with np.errstate(all="ignore"):
            A, b = p.equations(sub, geo)
        start = rows.start or 0
        status = self.status[rows]
        z_all = np.full((len(frames), nm + N_LOOP + p.nr), np.nan)
        for k, f in enumerate(frames):
            if k > 0 and frames[k - 1] != f - 1:
                self.qp.reset()  # a gap: nothing to warm-start from
            sol = self.qp.solve(A[k], b[k])
            t = start + f
            self._primal[t], self._dual[t], self._iter[t] = sol.primal_residual, sol.dual_residual, sol.iterations
            if sol.status != Status.OK:
                status[f] = sol.status
                continue
            z_all[k] = sol.z
            self._obj[t] = sol.objective
            muscle_q = A[k][:, :nm] @ sol.z[:nm]
            r = sol.z[nm + N_LOOP :]
            for j, v in enumerate(p.reserve_index):
                row = np.flatnonzero(p.rows == v)[0]
                tiny = 1e-9 * max(1.0, float(np.abs(b[k]).max()))
                if abs(r[j]) > tiny and abs(r[j]) > self.settings.reserve_share * (abs(r[j]) + abs(muscle_q[row])):
                    status[f] = Status.RESERVE_DOMINATED
        self.status[rows] = status
        good = np.isfinite(z_all).all(axis=1)
        idx = start + frames[good]
        a = z_all[good, :nm]
        self._a[idx], self._len[idx] = a, geo.lengths_m[good]
        self._r[idx], self.lam[idx] = z_all[good, nm + N_LOOP :], z_all[good, nm : nm + N_LOOP]
        good_tree = OpenTree(sub.torque[good], sub.wrenches[good], sub.placements[good], sub.evaluated[good], None)
        good_geo = PathGeometry(geo.lengths_m[good], geo.moment_arms[good], geo.points_m[good], geo.directions[good])
        self._w[idx] = p.contact_wrenches(self.statics, good_tree, good_geo, self.lam[idx], a * p.max_forces_N)

    def result(self) -> MuscleDrivenResult:
        """The analysis of every frame added, with each frame's status."""
        p, status = self.problem, self.status
        status[self.frames & (status == Status.OK) & ~np.isfinite(self._w).all(axis=(1, 2))] = Status.NON_FINITE
        valid = (status == Status.OK) | (status == Status.RESERVE_DOMINATED)
        for x in (self._a, self._len, self._r, self._obj, self._w):
            x[~valid] = np.nan
        wrenches = self._w[:, : len(MULTI_ACTUATOR_JOINTS)].copy()
        return MuscleDrivenResult(
            t_s=self.motion.t_s.copy(),
            muscle_names=p.muscles.names,
            max_forces_N=p.max_forces_N,
            activations=self._a,
            forces_N=self._a * p.max_forces_N,
            lengths_m=self._len,
            reserve_coordinates=p.reserve_coordinates,
            reserves=self._r,
            wrenches=JointWrenches.from_array(wrenches, MULTI_ACTUATOR_JOINTS),
            objective=self._obj,
            primal_residual=self._primal,
            dual_residual=self._dual,
            iterations=self._iter,
            status=status.astype(str),
            load_scale=self.load_scale,
        )

    @property
    def robot_plane_wrenches(self) -> np.ndarray:
        """F13, T13 (N, 6) of every frame: zero by construction (loop 1 carries nothing), kept for checks."""
        return self._w[:, THREE_ACTUATOR_JOINTS.index("13")]


def muscle_driven(
    limb: LimbModel,
    motion: Motion,
    Fd_N: np.ndarray,
    Td7_Nm: np.ndarray,
    muscles: MuscleSet | str | os.PathLike[str] | None = None,
    load_scale: float = 1.0,
    velocities: np.ndarray | None = None,
    accelerations: np.ndarray | None = None,
    settings: SOSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> MuscleDrivenResult:
    """Muscle-driven static optimization of a solved motion and the joint contact wrenches it implies.

    ``Fd_N`` (N, 3) frame 0 (N) and ``Td7_Nm`` (N, 3) frame 7 (N·m), times ``load_scale``; ``muscles`` a
    :class:`~limbmodel.muscles.muscleset.MuscleSet` or a muscle set file's path (default: the shipped set), carried onto
    ``limb``'s bones; ``velocities``/``accelerations`` (N, nv) make it dynamic (None: static). ``limb`` is not
    changed. Frames the displacement analysis did not solve keep their status.
    """
    run = MuscleDrivenRun(limb, motion, Fd_N, Td7_Nm, muscles, load_scale, velocities, accelerations, settings)
    for rows, chunk_progress in frame_chunks(len(motion), progress):
        run.add(rows, run.cut_tree(rows, chunk_progress))
    return run.result()
