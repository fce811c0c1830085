"""One set of rotation helpers: quaternions and matrices agree with each other and with MuJoCo."""
import math

import mujoco
import numpy as np

from shared.workcell import geometry as g

rng = np.random.default_rng(7)


def test_matrix_and_quaternion_round_trip_for_random_rotations():
    for _ in range(500):
        q = g.normalised_quat(rng.normal(size=4))
        m = g.quat_to_mat(q)
        assert np.allclose(m @ m.T, np.eye(3)) and math.isclose(np.linalg.det(m), 1.0)
        back = g.mat_to_quat(m)
        assert back[0] >= 0 and np.allclose(np.abs(back @ q), 1.0)


def test_quaternion_convention_is_mujocos():
    for _ in range(100):
        q = g.normalised_quat(rng.normal(size=4))
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, q)
        assert np.allclose(m.reshape(3, 3), g.quat_to_mat(q))


def test_z_onto_a_direction_and_a_camera_looking_at_a_target():
    for _ in range(200):
        d = rng.normal(size=3)
        assert np.allclose(g.quat_to_mat(g.quat_z_to(d))[:, 2], d / np.linalg.norm(d))
        pos, target = rng.normal(size=3), rng.normal(size=3)
        view = g.quat_to_mat(g.look_at_quat(pos, target))
        assert np.allclose(view[:, 2], -(target - pos) / np.linalg.norm(target - pos))  # looks along -z
        if abs(view[2, 2]) < 0.99:  # not straight up or down: image up never points below the horizon
            assert view[2, 1] >= -1e-9
    assert np.allclose(g.quat_to_mat(g.quat_z_to([0, 0, -1]))[:, 2], [0, 0, -1])
    down = g.quat_to_mat(g.look_at_quat([0, 0, 1], [0, 0, 0]))
    assert np.allclose(down[:, 1], [-1, 0, 0])  # straight down: image up is world -x


def test_yaw_and_pitch_turn_the_x_axis_as_documented():
    for yaw, pitch in rng.uniform(-1.5, 1.5, size=(50, 2)):
        want = [math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), -math.sin(pitch)]
        assert np.allclose(g.x_axis(g.yaw_pitch_quat(yaw, pitch)), want)
