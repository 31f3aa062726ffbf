"""Rotations and transforms, against hand-worked cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.config import OasisConfig, Transform
from onboard.frames import RigidTransform, quat_from_rot, rot_from_quat, rot_from_rpy, rpy_from_rot


def test_yaw_90_maps_north_to_east() -> None:
    # A body yawed 90 deg (facing east in NED): its forward axis x_body points east (world y).
    R = rot_from_rpy(0.0, 0.0, math.pi / 2)
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])


def test_positive_pitch_raises_the_nose() -> None:
    # FRD body, NED world: nose up means forward gets a negative z (up) component.
    R = rot_from_rpy(0.0, math.radians(30), 0.0)
    assert np.allclose(R @ [1, 0, 0], [math.cos(math.radians(30)), 0, -0.5])


def test_default_camera_mount_is_forward_looking_optical_frame() -> None:
    T = RigidTransform.from_config(OasisConfig().frames.body_T_camera)
    assert np.allclose(T.R @ [0, 0, 1], [1, 0, 0])  # optical axis z -> body forward
    assert np.allclose(T.R @ [1, 0, 0], [0, 1, 0])  # image right -> starboard
    assert np.allclose(T.R @ [0, 1, 0], [0, 0, 1])  # image down -> body down


@pytest.mark.parametrize("rpy", [(0.1, -0.2, 0.3), (-2.0, 1.2, -3.0), (0.0, 0.0, 0.0), (3.0, -1.5, 1.0)])
def test_euler_and_quaternion_round_trips(rpy: tuple[float, float, float]) -> None:
    R = rot_from_rpy(*rpy)
    assert np.allclose(rot_from_rpy(*rpy_from_rot(R)), R)
    q = quat_from_rot(R)
    assert q[0] >= 0 and math.isclose(np.linalg.norm(q), 1.0)
    assert np.allclose(rot_from_quat(q), R)


def test_quaternion_of_yaw_90() -> None:
    s = math.sqrt(0.5)
    assert np.allclose(quat_from_rot(rot_from_rpy(0, 0, math.pi / 2)), [s, 0, 0, s])


def test_transform_composition_and_inverse() -> None:
    world_T_body = RigidTransform(rot_from_rpy(0, 0, math.pi / 2), np.array([10.0, 0.0, 2.0]))
    body_T_sonar = RigidTransform.from_config(Transform(x=1.0))
    # a point 3 m ahead of the sonar: 4 m ahead of the body, which faces east from (10, 0, 2)
    p_world = (world_T_body @ body_T_sonar).apply([3.0, 0.0, 0.0])
    assert np.allclose(p_world, [10.0, 4.0, 2.0])
    assert np.allclose((world_T_body.inverse() @ world_T_body).matrix(), np.eye(4))
    pts = np.array([[1.0, 2.0, 3.0], [-1.0, 0.5, 0.0]])
    assert np.allclose(world_T_body.inverse().apply(world_T_body.apply(pts)), pts)
