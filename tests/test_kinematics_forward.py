"""Forward kinematics of the module chain (paper Fig. 2, Eqs. 3, 5) and the body frame (virtual chassis)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from kinematics import (
    GaitParams,
    RobotGeometry,
    body_frame,
    body_points,
    forward_kinematics,
    joint_angles,
    module_centres,
    morphology_beta,
)

pytestmark = pytest.mark.unit

GEOM = RobotGeometry()
ELL = GEOM.module_length_m
LIMIT = GEOM.bend_limit_rad
bends = arrays(np.float64, 5, elements=st.floats(-LIMIT, LIMIT))
planes = arrays(np.float64, 5, elements=st.floats(-2 * math.pi, 2 * math.pi))
PLANAR = morphology_beta("planar")
SIDEWINDING = morphology_beta("sidewinding")


def _rx(b: float) -> np.ndarray:
    c, s = math.cos(b), math.sin(b)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def test_straight_body_has_n_plus_one_module_lengths() -> None:
    frames = forward_kinematics(np.zeros(5), np.radians([10, 50, -70, 200, 3]), GEOM)
    pts = body_points(frames, GEOM)
    np.testing.assert_allclose(pts[:, 0], ELL * np.arange(7), atol=1e-15)
    np.testing.assert_allclose(pts[:, 1:], 0.0, atol=1e-15)
    assert np.linalg.norm(pts[-1] - pts[0]) == pytest.approx((5 + 1) * ELL)


def test_one_bend_by_hand_in_each_morphology() -> None:
    alpha = np.array([math.pi / 2, 0, 0, 0, 0])
    # planar: joint 0 turns the rest of the body toward +y in the horizontal plane
    tail = body_points(forward_kinematics(alpha, PLANAR, GEOM), GEOM)[-1]
    np.testing.assert_allclose(tail, [ELL, 5 * ELL, 0], atol=1e-15)
    # sidewinding: joint 0's plane is vertical (beta = 90 deg), so the same bend lifts the body to +z
    tail = body_points(forward_kinematics(alpha, SIDEWINDING, GEOM), GEOM)[-1]
    np.testing.assert_allclose(tail, [ELL, 0, 5 * ELL], atol=1e-15)


@given(bends)
def test_planar_morphology_keeps_every_frame_in_one_plane(alpha: np.ndarray) -> None:
    frames = forward_kinematics(alpha, PLANAR, GEOM)
    np.testing.assert_allclose(frames[:, :3, 2], np.tile([0, 0, 1], (6, 1)), atol=1e-12)
    np.testing.assert_allclose(frames[:, 2, 3], 0.0, atol=1e-15)


@given(planes)
def test_bending_axis_of_joint_i_is_at_absolute_beta_i(beta: np.ndarray) -> None:
    # Straight joints: whatever the upstream rolls, joint i bends about Rx(beta_i) z = (0, -sin, cos).
    frames = forward_kinematics(np.zeros(5), beta, GEOM)
    for i in range(5):
        axis = frames[i + 1, :3, 2]  # Rz(alpha_i) leaves the joint axis in place
        np.testing.assert_allclose(axis, [0, -math.sin(beta[i]), math.cos(beta[i])], atol=1e-12)


def test_sidewinding_morphology_alternates_vertical_and_horizontal_planes() -> None:
    for i in range(5):
        alpha = np.zeros(5)
        alpha[i] = 0.6
        pts = body_points(forward_kinematics(alpha, SIDEWINDING, GEOM), GEOM)
        moved = pts[i + 2 :] - pts[i + 1]  # downstream of joint i, relative to the joint
        if i % 2 == 0:  # vertical planes: the bend moves the body in x-z
            np.testing.assert_allclose(moved[:, 1], 0.0, atol=1e-15)
            assert np.all(np.abs(moved[:, 2]) > 1e-3)
        else:  # horizontal planes: in x-y
            np.testing.assert_allclose(moved[:, 2], 0.0, atol=1e-15)
            assert np.all(np.abs(moved[:, 1]) > 1e-3)


@settings(max_examples=60)
@given(bends, planes)
def test_frames_stay_orthonormal_and_chained(alpha: np.ndarray, beta: np.ndarray) -> None:
    frames = forward_kinematics(alpha, beta, GEOM)
    assert frames.shape == (6, 4, 4)
    rot = frames[:, :3, :3]
    np.testing.assert_allclose(
        rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3), (6, 3, 3)), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_array_equal(frames[:, 3], np.tile([0, 0, 0, 1], (6, 1)))
    np.testing.assert_array_equal(frames[0], np.eye(4))
    # consecutive origins one module length apart, along the parent's x axis
    steps = frames[1:, :3, 3] - frames[:-1, :3, 3]
    np.testing.assert_allclose(steps, ELL * frames[:-1, :3, 0], atol=1e-14)
    # each local transform is Rx(beta_i - beta_(i-1)) Rz(alpha_i) (independent matrix products)
    prev = np.concatenate([[0.0], beta[:-1]])
    for i in range(5):
        c, s = math.cos(alpha[i]), math.sin(alpha[i])
        local = _rx(beta[i] - prev[i]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        np.testing.assert_allclose(rot[i].T @ rot[i + 1], local, atol=1e-12)


@settings(max_examples=30)
@given(bends, planes)
def test_single_and_batched_paths_agree(alpha: np.ndarray, beta: np.ndarray) -> None:
    single = forward_kinematics(alpha, beta, GEOM)
    batched = forward_kinematics(np.stack([alpha, -alpha]), np.stack([beta, beta]), GEOM)
    np.testing.assert_allclose(batched[0], single, atol=1e-14)
    np.testing.assert_allclose(batched[1], forward_kinematics(-alpha, beta, GEOM), atol=1e-14)


def test_forward_kinematics_is_vectorised_and_checks_shape() -> None:
    rng = np.random.default_rng(1)
    alpha = rng.uniform(-1, 1, (3, 4, 5))
    frames = forward_kinematics(alpha, np.zeros(5), GEOM)
    assert frames.shape == (3, 4, 6, 4, 4)
    np.testing.assert_allclose(frames[2, 1], forward_kinematics(alpha[2, 1], np.zeros(5), GEOM), atol=1e-14)
    with pytest.raises(ValueError, match="n_joints"):
        forward_kinematics(np.zeros(4), np.zeros(4), GEOM)


def test_body_frame_of_a_straight_planar_body() -> None:
    frame = body_frame(forward_kinematics(np.zeros(5), PLANAR, GEOM), geometry=GEOM)
    np.testing.assert_allclose(frame[:3, 3], [3 * ELL, 0, 0], atol=1e-15)  # centres at 0.5 .. 5.5 modules
    np.testing.assert_allclose(frame[:3, 0], [-1, 0, 0], atol=1e-12)  # x head-ward
    np.testing.assert_allclose(frame[:3, 2], [0, 0, 1], atol=1e-12)  # z up
    np.testing.assert_allclose(frame[:3, 1], [0, -1, 0], atol=1e-12)  # y = z x x (the robot's left)


@settings(max_examples=60)
@given(bends, planes)
def test_body_frame_is_a_right_handed_principal_frame(alpha: np.ndarray, beta: np.ndarray) -> None:
    frames = forward_kinematics(alpha, beta, GEOM)
    frame = body_frame(frames, geometry=GEOM)
    rot = frame[:3, :3]
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-9)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-9)
    centres = module_centres(frames, GEOM)
    np.testing.assert_allclose(frame[:3, 3], centres.mean(axis=0), atol=1e-14)
    # x is the direction of largest spread: nothing spreads the centres more (independent SVD check)
    _, sing, vt = np.linalg.svd(centres - centres.mean(axis=0))
    if sing[0] - sing[1] > 1e-6:
        assert abs(float(vt[0] @ rot[:, 0])) == pytest.approx(1.0, abs=1e-6)
    assert float(rot[:, 0] @ (centres[0] - centres[-1])) >= 0  # head-ward


@pytest.mark.parametrize("gait", ["lateral_undulation", "sidewinding", "rolling"])
def test_body_frame_never_flips_between_ticks(gait: str) -> None:
    params = GaitParams(A=math.radians(60), xi=1.1, omega=0.5, A_h=math.radians(60), A_v=math.radians(30))
    t = np.arange(0, 4.0, 0.01)  # two wave periods at 100 Hz
    alpha, beta = joint_angles(gait, t, params)
    frames = forward_kinematics(alpha, beta, GEOM)
    previous = None
    axes = []
    for k in range(len(t)):
        previous = body_frame(frames[k], geometry=GEOM, previous=previous)
        axes.append(previous[:3, :3])
    rots = np.array(axes)
    for j in range(3):
        dots = np.einsum("ki,ki->k", rots[1:, :, j], rots[:-1, :, j])
        assert dots.min() > 0.85, (
            f"axis {j} turned by {math.degrees(math.acos(dots.min())):.0f} deg in one tick"
        )
    if gait == "lateral_undulation":  # planar: the fixed rule alone is stable too
        batched = body_frame(frames, geometry=GEOM)
        np.testing.assert_allclose(batched[:, :3, 2], np.tile([0, 0, 1], (len(t), 1)), atol=1e-9)
        dots = np.einsum("ki,ki->k", batched[1:, :3, 0], batched[:-1, :3, 0])
        assert dots.min() > 0.9
