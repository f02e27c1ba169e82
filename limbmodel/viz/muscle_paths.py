"""Muscle paths in the MeshCat animation (``limbmodel view --muscles``), coloured by activation.

Each straight segment of a muscle's path is a thin cylinder placed between its two points at every shown
frame. Its colour is its muscle's activation in one of :data:`ACTIVATION_LEVELS` bands, from blue (resting)
to red: each segment has one child cylinder per band and only the band of the frame's activation is visible
(MeshCat animates transforms and visibility, not colours). A frame without a muscle-driven result hides them.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np
import pinocchio as pin

ACTIVATION_LEVELS: tuple[tuple[float, int], ...] = (
    (0.0, 0x3B6FD8),
    (0.05, 0x46B3A0),
    (0.15, 0xE0B000),
    (0.30, 0xD62728),
)
"""(lowest activation of the band, its colour 0xRRGGBB), in increasing order."""
SEGMENT_RADIUS_M = 0.003
NODE = "muscles"


@dataclass(frozen=True)
class MusclePaths:
    """What the animation draws: path points (n, npts, 3, frame 0, m) at every trial frame, each segment's two
    point indices and muscle, and the activations (n, nm; NaN where there is no result)."""

    points_m: np.ndarray
    segment_from: np.ndarray
    segment_to: np.ndarray
    segment_muscle: np.ndarray
    activations: np.ndarray


def muscle_paths(limb, poses: np.ndarray, result, muscles) -> MusclePaths:
    """The paths of ``muscles`` (a MuscleSet on ``limb``'s bones) at the poses (n, nq), with ``result``'s
    activations (a :class:`~limbmodel.muscles.results.MuscleDrivenResult` of the same frames)."""
    from limbmodel.muscles.geometry import MuscleGeometry

    geometry = MuscleGeometry(limb, muscles)
    points = geometry.evaluate(poses).points_m
    return MusclePaths(points, geometry.segment_from, geometry.segment_to, geometry.segment_muscle, result.activations)


def level(activation: float) -> int:
    """The band of an activation (−1 for NaN)."""
    if not np.isfinite(activation):
        return -1
    return max(i for i, (low, _) in enumerate(ACTIVATION_LEVELS) if activation >= low or i == 0)


def add_muscle_nodes(meshcat: ModuleType, vis: Any, root: str, paths: MusclePaths) -> None:
    """One node per segment, with a child cylinder per activation band (1 m along +Y, centred at 0.5 m)."""
    lift = np.eye(4)
    lift[1, 3] = 0.5
    for s in range(len(paths.segment_from)):
        for b, (_, color) in enumerate(ACTIVATION_LEVELS):
            material = meshcat.geometry.MeshLambertMaterial(color=color, transparent=True, opacity=0.9)
            node = vis[f"{root}/{NODE}/s{s}/b{b}"]
            node.set_object(meshcat.geometry.Cylinder(1.0, SEGMENT_RADIUS_M), material)
            node.set_transform(lift)


def animate_muscles(frame: Any, root: str, paths: MusclePaths, k: int) -> None:
    """Place every segment at trial frame ``k`` in the animation ``frame`` and show its band."""
    up = np.array([0.0, 1.0, 0.0])
    for s, (a, b, m) in enumerate(zip(paths.segment_from, paths.segment_to, paths.segment_muscle, strict=True)):
        p, q = paths.points_m[k, a], paths.points_m[k, b]
        d = q - p
        length = float(np.linalg.norm(d))
        pose = np.eye(4)
        pose[:3, 3] = p
        band = level(float(paths.activations[k, m]))
        if length > 0:
            pose[:3, :3] = pin.Quaternion.FromTwoVectors(up, d / length).matrix()
        node = f"{root}/{NODE}/s{s}"
        frame[node].set_transform(pose)
        frame[node].set_property("scale", "vector3", [1.0, max(length, 1e-9), 1.0])
        for i in range(len(ACTIVATION_LEVELS)):
            frame[f"{node}/b{i}"].set_property("visible", "boolean", i == band)


def legend(paths: MusclePaths | None) -> list[tuple[int, str]]:
    """Legend entries of the activation bands (none without muscles)."""
    if paths is None:
        return []
    bounds = [low for low, _ in ACTIVATION_LEVELS] + [1.0]
    return [
        (color, f"muscle activation {bounds[i]:g}–{bounds[i + 1]:g}") for i, (_, color) in enumerate(ACTIVATION_LEVELS)
    ]
