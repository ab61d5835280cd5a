"""The meshcat replay page: what it draws and animates, read back from the page's own commands."""

import base64
import re
from pathlib import Path

import numpy as np
import pytest
import umsgpack
from scipy.spatial.transform import Rotation

from fjrtune.robot.drums import load_drums
from fjrtune.robot.model import STICK_GEOMETRY, build_arm, tip_position
from fjrtune.robot.params import load_params
from fjrtune.robot.replay import RUN_SPACING_M, ReplayRun, legend_html, replay_html, replay_page, replay_scene
from fjrtune.robot._trajectory import NOMINAL_POSE_RAD


# meshcat's static page replays each command as msgpack, base64 in a fetch() data URL
COMMAND = re.compile(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"')


def page_commands(text: str) -> list[dict]:
    """The meshcat commands a static page replays."""
    return [umsgpack.unpackb(base64.b64decode(m)) for m in COMMAND.findall(text)]


@pytest.fixture(scope="module")
def setup():
    p = load_params()
    arm = build_arm(p)
    t = np.arange(200) * 0.001
    sway = np.outer(np.sin(2 * np.pi * 5 * t), [0.3, 0.2, -0.2, 0.1, 0.3, -0.2, 0.4])
    runs = [ReplayRun("fjrtune", NOMINAL_POSE_RAD + sway, 0x1F5FA8),
            ReplayRun("heuristic", NOMINAL_POSE_RAD - sway, 0xE07B00)]
    return arm, p, load_drums(), t, runs


def test_every_run_draws_the_arm_its_stick_and_the_drums(setup):
    arm, _, drums, t, runs = setup
    cmds = page_commands(replay_page(replay_scene(arm, drums, t, runs, fps=50), legend_html(runs)))
    objects = {c["path"]: c["object"] for c in cmds if c["type"] == "set_object"}
    for run in runs:
        for g in arm.collision_model.geometryObjects:
            assert f"/meshcat/{run.label}/panda/{g.name}" in objects
        for d in drums:
            assert f"/meshcat/{run.label}/drums/{d.name}" in objects
    # the STL meshes are embedded, once per arm
    meshes = [o for o in objects.values() if o["geometries"][0]["type"] == "_meshfile"]
    n_stl = sum(g.meshPath.endswith(".stl") for g in arm.collision_model.geometryObjects)
    assert len(meshes) == 2 * n_stl > 0
    stick = objects[f"/meshcat/heuristic/panda/{STICK_GEOMETRY}"]["geometries"][0]
    assert stick["type"] == "CylinderGeometry" and stick["height"] == pytest.approx(0.35)
    # run k's base is k * RUN_SPACING_M along +y
    roots = {c["path"]: np.array(c["matrix"]).reshape(4, 4).T for c in cmds if c["type"] == "set_transform"}
    np.testing.assert_allclose(roots["/meshcat/heuristic"][:3, 3], [0.0, RUN_SPACING_M, 0.0])
    np.testing.assert_allclose(roots["/meshcat/fjrtune"][:3, 3], 0.0)


def test_animated_stick_ends_at_grip_and_tip(setup):
    """Each frame's stick pose (meshcat cylinder: centred, axis y) puts its ends at panda_hand_tcp
    and at the stick_tip frame of that run's pose at that time (Pinocchio forward kinematics)."""
    arm, p, drums, t, runs = setup
    fps = 50  # one frame every 20 samples of 1 ms
    (anim,) = [c for c in page_commands(replay_page(replay_scene(arm, drums, t, runs, fps=fps))) if c["type"] == "set_animation"]
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    data = arm.model.createData()
    grip_id = arm.model.getFrameId("panda_hand_tcp")
    objects = {c["path"]: c["object"] for c in page_commands(replay_page(replay_scene(arm, drums, t, runs, fps=fps)))
               if c["type"] == "set_object"}
    for run in runs:
        # without tip_m, the path is the forward kinematics of q (every 10th sample)
        line = objects[f"/meshcat/{run.label}/tip_path"]["geometries"][0]["data"]["attributes"]["position"]
        points = np.frombuffer(line["array"].data, dtype=np.float32).reshape(-1, 3)
        assert points.shape == (20, 3)
        np.testing.assert_allclose(points[7], tip_position(arm, data, run.q[70]), atol=1e-6)
        clip = clips[f"/meshcat/{run.label}/panda/{STICK_GEOMETRY}"]
        tracks = {tr["name"]: tr["keys"] for tr in clip["tracks"]}
        assert clip["fps"] == fps and len(tracks[".position"]) == 10
        for key_p, key_q in zip(tracks[".position"], tracks[".quaternion"]):
            q = run.q[20 * key_p["time"]]
            axis = Rotation.from_quat(key_q["value"]).as_matrix()[:, 1]  # three.js quaternion: x, y, z, w
            centre = np.array(key_p["value"])
            tip = tip_position(arm, data, q)
            np.testing.assert_allclose(centre + p.stick_length_m / 2 * axis, tip, atol=1e-9)
            np.testing.assert_allclose(centre - p.stick_length_m / 2 * axis, data.oMf[grip_id].translation, atol=1e-9)


def test_runs_must_match_the_time_base(setup):
    arm, _, drums, t, runs = setup
    with pytest.raises(ValueError, match="run 'fjrtune': q has shape \\(199, 7\\), expected \\(200, 7\\)"):
        replay_scene(arm, drums, t, [ReplayRun("fjrtune", runs[0].q[1:])])
    with pytest.raises(ValueError, match="labels must differ"):
        replay_scene(arm, drums, t, [runs[0], runs[0]])
    with pytest.raises(ValueError, match="no run"):
        replay_scene(arm, drums, t, [])


def test_single_run_page_for_the_command_line(setup):
    arm, _, drums, t, runs = setup
    text = replay_html(arm, drums, t, runs[0].q, tip_m=np.full((200, 3), 0.5))
    assert text.startswith("<!DOCTYPE html>") and "<title>fjrtune drumming replay</title>" in text
    assert "MeshCat.Viewer" in text
    lines = [c for c in page_commands(text) if c["path"] == "/meshcat/arm/tip_path"]
    # the given tip positions, every 10th sample
    positions = lines[0]["object"]["geometries"][0]["data"]["attributes"]["position"]
    assert positions["itemSize"] == 3 and positions["type"] == "Float32Array"
    # meshcat packs the points as float32 x, y, z per point in a msgpack extension
    points = np.frombuffer(positions["array"].data, dtype=np.float32)
    np.testing.assert_array_equal(points, np.full(3 * 20, 0.5, dtype=np.float32))


CHROMIUM = "/usr/lib/chromium/chromium"


@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="needs Debian's chromium package")
def test_page_animates_every_part_in_the_browser(setup, tmp_path):
    """In headless Chromium: every animated part is the drawn one (none left behind by command
    order), and the viewer puts run 1's stick tip where Pinocchio puts it, 1.6 m along +y."""
    playwright_sync = pytest.importorskip("playwright.sync_api")
    arm, p, drums, t, runs = setup
    path = tmp_path / "replay.html"
    path.write_text(replay_page(replay_scene(arm, drums, t, runs, fps=50), legend_html(runs)), encoding="utf-8")
    with playwright_sync.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
        try:
            page = browser.new_page()
            page.goto(path.as_uri())
            got = page.evaluate("""async () => {
                await fjrtune_replay;
                const animator = viewer.animator;
                animator.pause();
                animator.seek(0.1);  // frame 5: sample 100
                const stick = viewer.scene_tree.find(["meshcat", "heuristic", "panda", "drumstick"]).object;
                const root = viewer.scene_tree.find(["meshcat"]).object;
                stick.updateWorldMatrix(true, false);
                return {n: animator.actions.length,
                        attached: animator.actions.filter(a => a.getRoot().parent !== null).length,
                        root: Array.from(root.matrixWorld.elements), stick: Array.from(stick.matrixWorld.elements)};
            }""")
        finally:
            browser.close()
    assert got["n"] == got["attached"] == 2 * arm.collision_model.ngeoms
    # three.js stores matrices column-major; its world is y-up, meshcat's /meshcat node turns it z-up
    world = np.linalg.solve(np.array(got["root"]).reshape(4, 4).T, np.array(got["stick"]).reshape(4, 4).T)
    tip = world[:3, 3] + p.stick_length_m / 2 * world[:3, 1]  # meshcat cylinder: centred, axis y
    expected = tip_position(arm, arm.model.createData(), runs[1].q[100]) + [0.0, RUN_SPACING_M, 0.0]
    np.testing.assert_allclose(tip, expected, atol=1e-5)
