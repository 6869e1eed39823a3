"""Scene geometry without a server: module meshes sized from the geometry, cables from paper Eq. 1."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import kinematics as kin
from server.scene.cables import (
    SLACK_RGB,
    CableStyle,
    cable_anchors,
    cable_polylines,
    load_colors,
    rolling_base_frames,
    segment_colors,
    segments_from_polylines,
)
from server.scene.meshes import (
    ROLLING_BASE_RGB,
    ghost_parts,
    layout,
    module_parts,
    rolling_base_parts,
)

pytestmark = pytest.mark.unit

GEOM = kin.RobotGeometry()


def _radial_extent(vertices: np.ndarray) -> float:
    return float(np.hypot(vertices[:, 1], vertices[:, 2]).max())


@pytest.mark.parametrize("diameter", [0.065, 0.09])
def test_module_housing_has_the_configured_diameter_and_stays_within_its_module(diameter: float) -> None:
    geom = kin.RobotGeometry(diameter_m=diameter, module_length_m=0.15)
    for k in range(geom.n_joints + 1):
        housing = next(p for p in module_parts(geom, k) if p.name == "housing")
        assert _radial_extent(housing.vertices) == pytest.approx(diameter / 2, rel=1e-3)
        assert housing.vertices[:, 0].min() >= -diameter / 2 * 0.61  # only the head's nose pokes forward
        assert housing.vertices[:, 0].max() <= geom.module_length_m + 1e-9


def test_every_module_but_the_head_carries_the_pin_of_the_joint_before_it() -> None:
    names = [{p.name for p in module_parts(GEOM, k)} for k in range(GEOM.n_joints + 1)]
    assert "joint" not in names[0]
    assert all("joint" in n for n in names[1:])
    pin_part = next(p for p in module_parts(GEOM, 1) if p.name == "joint")
    # The pin lies along z through the pivot (x = 0): the bending axis of kinematics.forward.
    at_pivot = np.abs(pin_part.vertices[:, 0]) < 1e-9
    assert np.abs(pin_part.vertices[at_pivot, 2]).max() > GEOM.diameter_m / 2 * 0.9


def test_rolling_base_is_a_distinct_part_behind_the_pivot() -> None:
    parts = rolling_base_parts(GEOM)
    ring = next(p for p in parts if p.name == "ring")
    assert ring.color == ROLLING_BASE_RGB
    assert {p.color for p in module_parts(GEOM, 2)}.isdisjoint({ROLLING_BASE_RGB})
    lay = layout(GEOM)
    assert ring.vertices[:, 0].max() == pytest.approx(-lay.gap)
    # The gap clears the cable guides at +-Lj, so the cables are visible.
    assert lay.gap > GEOM.joint_offset_m
    assert lay.housing_start > GEOM.joint_offset_m


def test_meshes_are_closed_triangle_meshes_and_the_ghost_merges_them() -> None:
    parts = module_parts(GEOM, 3)
    for p in parts:
        mesh = trimesh.Trimesh(p.vertices, p.faces, process=False)
        assert mesh.faces.shape[1] == 3
        assert p.faces.max() < len(p.vertices)
    ghost = ghost_parts(parts)
    assert len(ghost.vertices) == sum(len(p.vertices) for p in parts)
    assert len(ghost.faces) == sum(len(p.faces) for p in parts)
    assert ghost.faces.max() == len(ghost.vertices) - 1


def _random_pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    alpha = rng.uniform(-GEOM.bend_limit_rad, GEOM.bend_limit_rad, GEOM.n_joints)
    beta = rng.uniform(-np.pi, np.pi, GEOM.n_joints)
    return alpha, beta


@pytest.mark.parametrize("seed", range(5))
def test_cable_chords_are_the_exact_lengths_of_eq1(seed: int) -> None:
    alpha, beta = _random_pose(np.random.default_rng(seed))
    frames = kin.forward_kinematics(alpha, beta, GEOM)
    anchors = cable_anchors(frames, alpha, GEOM)
    chord = np.linalg.norm(anchors[:, :, 1] - anchors[:, :, 0], axis=-1)
    left, right = kin.cable_lengths(alpha, GEOM)
    np.testing.assert_allclose(chord[:, 0], left, atol=1e-12)
    np.testing.assert_allclose(chord[:, 1], right, atol=1e-12)


def test_taut_cables_are_straight_and_slack_cables_sag_by_their_excess() -> None:
    rng = np.random.default_rng(7)
    alpha, beta = _random_pose(rng)
    frames = kin.forward_kinematics(alpha, beta, GEOM)
    left, right = kin.cable_lengths(alpha, GEOM)
    extra = np.array([0.0, 0.002, 0.004, 0.0, 0.001])
    style = CableStyle(segments=40, max_sag_ratio=10.0)
    points, excess = cable_polylines(frames, alpha, (left + extra, right), GEOM, style=style)
    np.testing.assert_allclose(excess[:, 0], extra, atol=1e-12)
    np.testing.assert_allclose(excess[:, 1], 0.0, atol=1e-12)
    arc = np.linalg.norm(np.diff(points, axis=2), axis=-1).sum(axis=-1)
    np.testing.assert_allclose(arc[:, 1], right, atol=1e-12)  # taut: the straight chord
    # Slack: the drawn curve is as long as the cable (shallow-parabola model, within 10 % of the excess).
    np.testing.assert_allclose(arc[:, 0] - left, extra, atol=0.1 * extra.max())
    # ...and bows outward, to the cable's own side (left = -y of the rolling base).
    mid = points[1, 0, 20]
    straight = 0.5 * (points[1, 0, 0] + points[1, 0, -1])
    base_y = rolling_base_frames(frames, alpha)[1, :3, 1]
    assert float(np.dot(mid - straight, base_y)) < 0


def test_load_colours_grey_when_slack_and_redder_with_load() -> None:
    excess = np.zeros((3, 2))
    excess[2, 1] = 0.01
    loads = np.array([[0.0, 10.0], [25.0, 50.0], [80.0, 80.0]])
    rgb = load_colors(loads, excess, style=CableStyle(load_full_scale_pct=50.0)).astype(int)
    assert tuple(rgb[2, 1]) == tuple(SLACK_RGB.astype(int))
    red_minus_green = rgb[..., 0] - rgb[..., 1]
    order = [(0, 0), (0, 1), (1, 0), (1, 1)]
    values = [red_minus_green[i] for i in order]
    assert values == sorted(values) and values[0] < 0 < values[-1]
    assert tuple(rgb[1, 1]) == tuple(rgb[2, 0])  # both at or beyond full scale
    assert tuple(load_colors(-loads, excess)[0, 1]) == tuple(load_colors(loads, excess)[0, 1])  # sign-free


def test_segments_and_colours_line_up_for_add_line_segments() -> None:
    alpha = np.zeros(GEOM.n_joints)
    frames = kin.forward_kinematics(alpha, alpha, GEOM)
    style = CableStyle(segments=6)
    left, right = kin.cable_lengths(alpha, GEOM)
    points, excess = cable_polylines(frames, alpha, (left, right), GEOM, style=style)
    seg = segments_from_polylines(points)
    assert seg.shape == (GEOM.n_joints * 2 * 6, 2, 3)
    np.testing.assert_allclose(seg[1:6, 0], seg[0:5, 1])  # consecutive segments share endpoints
    cols = segment_colors(load_colors(np.zeros((GEOM.n_joints, 2)), excess), 6)
    assert cols.shape == seg.shape and cols.dtype == np.uint8
