"""The 3D view draws the simulator's own arm: same Pinocchio model, its drumstick where it strikes."""

import socket

import numpy as np
import pytest

from fjrtune.app.scene import RobotScene, load_drums, load_panda
from fjrtune.robot.model import STICK_GEOMETRY, build_arm, tip_position
from fjrtune.robot.params import load_params


def test_scene_model_is_the_simulators():
    robot = load_panda()
    # run_drumming and the FRF measurement simulate build_arm(load_params())
    sim = build_arm(load_params())
    assert robot.model is robot.arm.model
    assert robot.model == sim.model  # pinocchio compares joints, inertias, frames, limits
    assert robot.model.nq == 7 and robot.arm.tip_frame_id == sim.tip_frame_id
    assert robot.visual_model is robot.arm.visual_model
    assert [g.name for g in robot.visual_model.geometryObjects] == [g.name for g in sim.visual_model.geometryObjects]
    assert np.all(robot.q_neutral >= sim.lower_limits_rad) and np.all(robot.q_neutral <= sim.upper_limits_rad)


@pytest.fixture(scope="module")
def server():
    viser = pytest.importorskip("viser")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    srv = viser.ViserServer(host="127.0.0.1", port=port)
    yield srv
    srv.stop()


def _quat_wxyz_to_matrix(wxyz) -> np.ndarray:
    w, x, y, z = np.asarray(wxyz, dtype=float) / np.linalg.norm(wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def test_viser_scene_draws_the_drumstick_at_the_tip(server):
    """The drumstick node's pose in viser (centred cylinder, axis z) puts its end at the
    simulator's stick_tip at the shown pose."""
    robot = load_panda()
    params = load_params()
    scene = RobotScene(server.scene, robot, load_drums())
    handle = scene.viz.frames[f"/panda/visual/{STICK_GEOMETRY}"]
    data = robot.model.createData()
    for q in (robot.q_neutral, np.array([0.4, -0.2, 0.3, -1.9, 0.2, 1.7, 0.1])):
        scene.show(q)
        axis = _quat_wxyz_to_matrix(handle.wxyz)[:, 2]
        end = np.asarray(handle.position) + params.stick_length_m / 2 * axis
        np.testing.assert_allclose(end, tip_position(robot.arm, data, q), atol=1e-6)
    with pytest.raises(ValueError, match="pose has 6 joint angles, the arm has 7"):
        scene.show(np.zeros(6))
