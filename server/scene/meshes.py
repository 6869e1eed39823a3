"""Meshes of the module chain, made with trimesh and sized from ``RobotGeometry``.

Frames follow ``kinematics.forward``: module k's frame sits at its head end with x along the
body toward the tail, so the module spans x in [0, l]. Joint i's pivot is the origin of module
i+1's frame and bends about its z axis. Each module is drawn in two rigid pieces:

- the *module* (frame T_k): housing, a stripe on +y that shows its roll, and (k >= 1) the
  tongue and pivot pin of joint k-1 at x = 0; the head gets a nose, the tail a cap;
- the *rolling base* of joint i (frame T_(i+1) Rz(-alpha_i), i.e. after the roll and before
  the bend): the geared ring at the tail of module i and the fork that holds the pin.

The open gap around each pivot leaves the two cables of the joint visible.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
import numpy.typing as npt
import trimesh

from kinematics import RobotGeometry

FloatArray = npt.NDArray[np.float64]

HOUSING_RGB = (70, 130, 180)
"""Module housing: steel blue."""
STRIPE_RGB = (25, 35, 60)
"""Roll marker stripe on each module's +y side."""
ROLLING_BASE_RGB = (235, 140, 30)
"""Rolling-base ring and fork: orange, so the part that turns the bending plane stands out."""
JOINT_RGB = (235, 200, 60)
"""Bending-joint tongue and pivot pin: yellow."""
GHOST_RGB = (120, 170, 255)
"""Commanded ghost body: one translucent colour."""
GHOST_OPACITY = 0.28
UNCERTAIN_RGB = (192, 38, 211)
"""Not observable: the sweep over a joint's allowed bends and the housing of the module it carries
(fuchsia: no other part, and no cable load colour, uses it)."""
UNCERTAIN_OPACITY = 0.5
FAN_SEGMENTS = 24
"""Arc segments of an uncertainty sweep (fixed, so its vertex count never changes)."""


@dataclass(frozen=True)
class MeshPart:
    """One coloured mesh in a node's local frame."""

    name: str
    """Scene-node name suffix."""
    vertices: npt.NDArray[np.float32]
    """(V, 3) vertex positions, metres."""
    faces: npt.NDArray[np.uint32]
    """(F, 3) triangle indices."""
    color: tuple[int, int, int]
    """RGB 0..255."""


@dataclass(frozen=True)
class ModuleLayout:
    """Where the parts sit along a module, metres (derived from the geometry)."""

    length: float
    """Module length l."""
    radius: float
    """Body radius d/2."""
    gap: float
    """Half-width of the open gap around each pivot (clears the cable guides at +-Lj)."""
    ring: float
    """Axial length of the rolling-base ring."""

    @property
    def housing_start(self) -> float:
        return self.gap

    @property
    def housing_end(self) -> float:
        return self.length - self.gap - self.ring


def layout(geometry: RobotGeometry) -> ModuleLayout:
    """Part positions for ``geometry``: the gap clears the cable guides (Lj) but keeps a housing."""
    ell = geometry.module_length_m
    gap = float(np.clip(1.15 * geometry.joint_offset_m, 0.10 * ell, 0.30 * ell))
    ring = 0.14 * ell
    return ModuleLayout(length=ell, radius=geometry.diameter_m / 2, gap=gap, ring=ring)


def _along_x(x0: float, x1: float) -> npt.NDArray[np.float64]:
    """Transform putting a z-axis primitive (centred, height x1-x0) onto the x axis between x0 and x1."""
    rot = trimesh.transformations.rotation_matrix(np.pi / 2, [0.0, 1.0, 0.0])
    rot[:3, 3] = [(x0 + x1) / 2, 0.0, 0.0]
    return rot


def _cylinder_x(x0: float, x1: float, radius: float, sections: int = 32) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(
        radius=radius, height=x1 - x0, sections=sections, transform=_along_x(x0, x1)
    )


def _box(center: tuple[float, float, float], extents: tuple[float, float, float]) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(center))


def _part(name: str, meshes: list[trimesh.Trimesh], color: tuple[int, int, int]) -> MeshPart:
    # Typed as returning a Geometry; a list of Trimesh always concatenates to a Trimesh.
    mesh = cast(trimesh.Trimesh, trimesh.util.concatenate(meshes))
    return MeshPart(
        name=name,
        vertices=np.asarray(mesh.vertices, dtype=np.float32),
        faces=np.asarray(mesh.faces, dtype=np.uint32),
        color=color,
    )


def module_parts(geometry: RobotGeometry, k: int) -> list[MeshPart]:
    """Meshes of module ``k`` (0 = head .. N = tail) in its own frame."""
    lay = layout(geometry)
    n = geometry.n_joints
    r, ell = lay.radius, lay.length
    x0 = 0.05 * ell if k == 0 else lay.housing_start
    x1 = 0.95 * ell if k == n else lay.housing_end
    housing = [_cylinder_x(x0, x1, r)]
    if k == 0:
        nose = trimesh.creation.icosphere(subdivisions=2, radius=r)
        nose.apply_scale((0.6, 1.0, 1.0))
        nose.apply_translation((x0, 0.0, 0.0))
        housing.append(nose)
    if k == n:
        housing.append(_cylinder_x(x1, ell, 0.8 * r))
    stripe = _box(((x0 + x1) / 2, 0.97 * r, 0.0), (0.9 * (x1 - x0), 0.1 * r, 0.35 * r))
    parts = [_part("housing", housing, HOUSING_RGB), _part("stripe", [stripe], STRIPE_RGB)]
    if k >= 1:
        tongue = _box((lay.housing_start / 2, 0.0, 0.0), (lay.housing_start, 0.9 * r, 0.34 * r))
        pin = trimesh.creation.cylinder(radius=0.16 * r, height=1.9 * r, sections=20)
        parts.append(_part("joint", [tongue, pin], JOINT_RGB))
    return parts


def rolling_base_parts(geometry: RobotGeometry) -> list[MeshPart]:
    """Meshes of one rolling base in its frame (origin at the pivot, x toward the tail, pin along z)."""
    lay = layout(geometry)
    r = lay.radius
    ring = _cylinder_x(-lay.gap - lay.ring, -lay.gap, 1.04 * r)
    ear_len = lay.gap + 0.25 * r
    ears = [
        _box(((ear_len / 2) - lay.gap, 0.0, z * 0.72 * r), (ear_len, 0.9 * r, 0.22 * r)) for z in (-1.0, 1.0)
    ]
    return [_part("ring", [ring], ROLLING_BASE_RGB), _part("fork", ears, ROLLING_BASE_RGB)]


def ghost_parts(parts: list[MeshPart], name: str = "ghost") -> MeshPart:
    """All parts merged into one mesh for the translucent commanded body."""
    verts: list[npt.NDArray[np.float32]] = []
    faces: list[npt.NDArray[np.uint32]] = []
    offset = 0
    for p in parts:
        verts.append(p.vertices)
        faces.append(p.faces + offset)
        offset += len(p.vertices)
    return MeshPart(name, np.concatenate(verts), np.concatenate(faces).astype(np.uint32), GHOST_RGB)


def fan_vertices(lo: float, hi: float, *, inner: float, outer: float,
                 segments: int = FAN_SEGMENTS) -> npt.NDArray[np.float32]:
    """(2 (segments + 1), 3) vertices of an annular sector about z from angle ``lo`` to ``hi`` (rad).

    Inner arc first, then outer arc, in the plane z = 0 of a rolling base (x toward the tail): the bends
    joint i may have, with the pivot at the origin. Only the vertices move from frame to frame.
    """
    theta = np.linspace(lo, hi, segments + 1)
    ring = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
    return np.concatenate([inner * ring, outer * ring]).astype(np.float32)


def fan_faces(segments: int = FAN_SEGMENTS) -> npt.NDArray[np.uint32]:
    """The triangles of :func:`fan_vertices` (two per segment; draw double-sided)."""
    k = np.arange(segments)
    outer = k + segments + 1
    tris = np.concatenate([np.stack([k, outer, k + 1], axis=1), np.stack([k + 1, outer, outer + 1], axis=1)])
    return tris.astype(np.uint32)
