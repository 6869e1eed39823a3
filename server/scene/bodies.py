"""One body drawing's scene nodes (nested as the kinematic chain) and the fuchsia interval sweeps of the
joints whose bend the cables cannot tell."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import viser

import kinematics as kin
from server.scene.meshes import (
    GHOST_OPACITY,
    HOUSING_RGB,
    UNCERTAIN_OPACITY,
    UNCERTAIN_RGB,
    MeshPart,
    fan_faces,
    fan_vertices,
    ghost_parts,
    layout,
    module_parts,
    rolling_base_parts,
)
from server.scene.poses import MeasuredBends, pose_matrix
from server.scene.props import set_pose

FloatArray = npt.NDArray[np.float64]


class BodyNodes:
    """The nodes of one body drawing, nested as the kinematic chain of ``kinematics.forward``.

    ``m0`` is the head frame; rolling base ``b<i>`` is a child of module i at Trans(l, 0, 0) Rx(beta_rel_i),
    and module i+1 is a child of that base at Rz(alpha_i). So a tick only turns N modules about z
    (and the bases when beta moves): no positions change and no world frames are sent.
    """

    def __init__(self, scene: viser.SceneApi, root: str, geometry: kin.RobotGeometry, *, ghost: bool) -> None:
        n = geometry.n_joints
        self.group = scene.add_frame(root, show_axes=False)
        self.modules: list[viser.FrameHandle] = []
        self.bases: list[viser.FrameHandle] = []
        self.base_paths: list[str] = []
        self.housings: list[viser.MeshHandle] = []
        """Module k's housing mesh (the whole ghost of the commanded body)."""
        self.meshes: list[viser.MeshHandle] = []
        """Every mesh of the body (restyled as a whole)."""
        base_parts = rolling_base_parts(geometry)
        parent = root
        for k in range(n + 1):
            if k > 0:
                parent = f"{parent}/b{k - 1}"
                base = scene.add_frame(parent, show_axes=False, position=(geometry.module_length_m, 0.0, 0.0))
                self.meshes.extend(_add_parts(scene, parent, base_parts, ghost=ghost).values())
                self.bases.append(base)
                self.base_paths.append(parent)
            parent = f"{parent}/m{k}"
            self.modules.append(scene.add_frame(parent, show_axes=False))
            meshes = _add_parts(scene, parent, module_parts(geometry, k), ghost=ghost)
            self.housings.append(meshes["ghost" if ghost else "housing"])
            self.meshes.extend(meshes.values())
        self._planes: tuple[float, ...] | None = None

    def set_joints(self, alpha: FloatArray, beta: FloatArray) -> None:
        """Turn the chain to bends ``alpha`` and absolute planes ``beta`` (rad)."""
        half = 0.5 * np.asarray(alpha, dtype=np.float64)
        for node, c, s in zip(self.modules[1:], np.cos(half), np.sin(half), strict=True):
            set_pose(node, wxyz=(c, 0.0, 0.0, s))  # Rz(alpha_i)
        # The planes change only with the morphology: most frames compare floats and stop here.
        planes = tuple(np.asarray(beta, dtype=np.float64).tolist())
        if planes != self._planes:
            self._planes = planes
            half = 0.5 * kin.relative_roll(beta)
            for node, c, s in zip(self.bases, np.cos(half), np.sin(half), strict=True):
                set_pose(node, wxyz=(c, s, 0.0, 0.0))  # Rx(beta_rel_i)

    def module_frames(self) -> FloatArray:
        """(N+1, 4, 4) module frames in the head frame, composed from the nodes' local poses."""
        out = [pose_matrix(self.modules[0].wxyz, self.modules[0].position)]
        for base, module in zip(self.bases, self.modules[1:], strict=True):
            local = pose_matrix(base.wxyz, base.position) @ pose_matrix(module.wxyz, module.position)
            out.append(out[-1] @ local)
        return np.stack(out)


def _add_parts(
    scene: viser.SceneApi, parent: str, parts: list[MeshPart], *, ghost: bool
) -> dict[str, viser.MeshHandle]:
    if ghost:
        g = ghost_parts(parts)
        return {"ghost": scene.add_mesh_simple(
            f"{parent}/ghost", g.vertices, g.faces, color=g.color, opacity=GHOST_OPACITY,
            cast_shadow=False, receive_shadow=False,
        )}
    # Shadows on the ground only: self-shadowing costs a lot under software WebGL and adds little.
    return {
        p.name: scene.add_mesh_simple(
            f"{parent}/{p.name}", p.vertices, p.faces, color=p.color, cast_shadow=True, receive_shadow=False
        )
        for p in parts
    }


class Uncertainty:
    """Per joint of the measured body: a fuchsia sweep over [lo, hi] and the carried module's tint.

    The sweeps are children of the rolling bases (the frame after the roll, before the bend), created
    once and hidden; a frame only toggles them and moves their vertices when the interval changes.
    """

    MOVE_RAD = np.radians(0.25)
    """Smallest change of an interval edge that is re-sent (keeps a still interval off the wire)."""

    def __init__(self, scene: viser.SceneApi, body: BodyNodes, geometry: kin.RobotGeometry) -> None:
        lay = layout(geometry)
        self._radii = (1.15 * lay.radius, 1.1 * lay.length)
        limit = geometry.bend_limit_rad
        self.fans: list[viser.MeshHandle] = [
            scene.add_mesh_simple(
                f"{path}/uncertain", self._vertices(-limit, limit), fan_faces(), color=UNCERTAIN_RGB,
                opacity=UNCERTAIN_OPACITY, side="double", cast_shadow=False, receive_shadow=False,
                visible=False,
            )
            for path in body.base_paths
        ]
        self._housings = body.housings[1:]
        self._shown = [False] * len(self.fans)
        self._edges = [(np.nan, np.nan)] * len(self.fans)

    def _vertices(self, lo: float, hi: float) -> npt.NDArray[np.float32]:
        return fan_vertices(lo, hi, inner=self._radii[0], outer=self._radii[1])

    def update(self, bends: MeasuredBends | None) -> None:
        """Show the sweep (and tint) of exactly the joints that are not observable."""
        for i, fan in enumerate(self.fans):
            show = bends is not None and not bool(bends.observable[i])
            if show and bends is not None:
                lo, hi = float(bends.lo[i]), float(bends.hi[i])
                old_lo, old_hi = self._edges[i]
                if not (abs(lo - old_lo) < self.MOVE_RAD and abs(hi - old_hi) < self.MOVE_RAD):
                    fan.vertices = self._vertices(lo, hi)
                    self._edges[i] = (lo, hi)
            if show != self._shown[i]:
                self._shown[i] = show
                fan.visible = show
                self._housings[i].color = UNCERTAIN_RGB if show else HOUSING_RGB

    def shown(self) -> tuple[bool, ...]:
        return tuple(self._shown)
