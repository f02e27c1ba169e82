"""Muscle path geometry on the limb's Pinocchio model: lengths, moment arms, and the forces on the bones.

A path is straight segments between points fixed in the bones. Its length is the sum of the
segment lengths, from the bone frames' placements. The moment arms are the generalized-force map
R = −∂L/∂q (nm × nv; m for an angle, dimensionless for a translation), exact, from the bone frames'
Jacobians (``pinocchio.computeJointJacobians`` and ``getFrameJacobian`` in LOCAL_WORLD_ALIGNED): a point
p of bone b moves with J_p = J_lin(b) − [p − o_b]× J_ang(b), and ∂L/∂q = Σ_k u_kᵀ (J_{k+1} − J_k) with u_k
the unit vector of segment k. A muscle of tension F (N) then exerts the generalized force R F on the open
tree, and the forces F u_k on the bone of point k at p_k and −F u_k on the bone of point k+1 at p_{k+1}.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from limbmodel.errors import InvalidParameterError
from limbmodel.model.limb import LimbModel
from limbmodel.muscles.muscleset import MuscleSet
from limbmodel.muscles.registration import BONES

BONE_FRAMES: dict[str, str] = {"humerus": "humerus", "radius": "radius", "ulna": "ulna"}
"""Pinocchio body frame of each moving bone (the URDF links; ``ground`` is the universe)."""


@dataclass(frozen=True)
class PathGeometry:
    """Muscle geometry of n frames.

    ``lengths_m`` (n, nm); ``moment_arms`` R (n, nm, nv), m or dimensionless; ``points_m`` (n, npts, 3)
    the path points in frame 0; ``directions`` (n, nseg, 3) each segment's unit vector (from its first
    point to its second).
    """

    lengths_m: np.ndarray
    moment_arms: np.ndarray
    points_m: np.ndarray
    directions: np.ndarray


class MuscleGeometry:
    """Path lengths and moment arms of a muscle set on a limb (module docstring).

    ``muscles`` must be in ``limb``'s bone frames (:meth:`MuscleSet.for_limb` of ``limb.params``).
    """

    def __init__(self, limb: LimbModel, muscles: MuscleSet):
        if muscles.params != limb.params:
            raise InvalidParameterError(
                "the muscle set is not on this limb's bones; use muscles.for_limb(limb.params) first"
            )
        self.limb, self.muscles = limb, muscles
        model = limb.model
        self._frame_ids = [model.getFrameId(BONE_FRAMES[b]) for b in BONES[1:]]
        self._data = model.createData()
        bone_index = {b: i for i, b in enumerate(BONES)}
        points, bones, seg_from, seg_to, seg_muscle = [], [], [], [], []
        for i, m in enumerate(muscles):
            first = len(points)
            for p in m.points:
                points.append(p.position_m)
                bones.append(bone_index[p.bone])
            for k in range(first, len(points) - 1):
                seg_from.append(k)
                seg_to.append(k + 1)
                seg_muscle.append(i)
        self.local_points = np.array(points)
        """Every path point (npts, 3) in its bone's frame, m, muscle by muscle in path order."""
        self.point_bones = np.array(bones)
        """The bone of each point, as an index in :data:`~limbmodel.muscles.registration.BONES`."""
        self.segment_from, self.segment_to = np.array(seg_from), np.array(seg_to)
        self.segment_muscle = np.array(seg_muscle)
        self._sum = np.zeros((len(muscles), len(seg_from)))
        self._sum[self.segment_muscle, np.arange(len(seg_from))] = 1.0

    @property
    def nv(self) -> int:
        return self.limb.model.nv

    def bone_frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per frame and bone (ground first): rotation (n, 4, 3, 3), origin (n, 4, 3) in frame 0, and the
        LOCAL_WORLD_ALIGNED Jacobian (n, 4, 6, nv) (linear rows first; ground's is zero)."""
        model, data = self.limb.model, self._data
        n, nv = len(q), model.nv
        rot = np.repeat(np.eye(3)[None, None], n, axis=0).repeat(len(BONES), axis=1)
        origin = np.zeros((n, len(BONES), 3))
        jac = np.zeros((n, len(BONES), 6, nv))
        frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        for t in range(n):
            pin.computeJointJacobians(model, data, q[t])
            pin.updateFramePlacements(model, data)
            for k, fid in enumerate(self._frame_ids, start=1):
                placement = data.oMf[fid]
                rot[t, k], origin[t, k] = placement.rotation, placement.translation
                jac[t, k] = pin.getFrameJacobian(model, data, fid, frame)
        return rot, origin, jac

    def evaluate(self, q: np.ndarray) -> PathGeometry:
        """Lengths, moment arms, points and segment directions at the configurations q (n, nq)."""
        q = np.atleast_2d(np.asarray(q, float))
        rot, origin, jac = self.bone_frames(q)
        b = self.point_bones
        arm = np.einsum("npij,pj->npi", rot[:, b], self.local_points)  # p − o_b in frame 0
        points = origin[:, b] + arm
        d = points[:, self.segment_to] - points[:, self.segment_from]
        seg_len = np.linalg.norm(d, axis=2)
        u = d / seg_len[..., None]
        # uᵀ J_p = uᵀ J_lin − (u × arm)ᵀ J_ang  (J_p = J_lin − [arm]× J_ang), at each segment's two ends
        dl = np.zeros((len(q), len(u[0]), self.nv))
        for ends, sign in ((self.segment_to, 1.0), (self.segment_from, -1.0)):
            bone = b[ends]
            dl += sign * np.matmul(u[..., None, :], jac[:, bone, :3])[..., 0, :]
            dl -= sign * np.matmul(np.cross(u, arm[:, ends])[..., None, :], jac[:, bone, 3:])[..., 0, :]
        lengths = seg_len @ self._sum.T
        moment_arms = -np.einsum("ms,nsv->nmv", self._sum, dl)
        return PathGeometry(lengths, moment_arms, points, u)

    def lengths(self, q: np.ndarray) -> np.ndarray:
        """Path lengths (n, nm) at q (n, nq), m, from the placements alone (for finite differences)."""
        model, data = self.limb.model, self._data
        q = np.atleast_2d(np.asarray(q, float))
        out = np.empty((len(q), len(self.muscles)))
        for t in range(len(q)):
            pin.forwardKinematics(model, data, q[t])
            pin.updateFramePlacements(model, data)
            rot = [np.eye(3)] + [data.oMf[f].rotation for f in self._frame_ids]
            origin = [np.zeros(3)] + [data.oMf[f].translation for f in self._frame_ids]
            pairs = zip(self.point_bones, self.local_points, strict=True)
            points = np.array([origin[k] + rot[k] @ p for k, p in pairs])
            seg = np.linalg.norm(points[self.segment_to] - points[self.segment_from], axis=1)
            out[t] = self._sum @ seg
        return out
