"""A standalone replay of a drumming run: meshcat's static HTML, opened without a server.

The scene is built with meshcat's own ``Visualizer``, commands and animation, recorded by an
in-process window instead of meshcat's ZMQ server, and written as the same static HTML page that
``Visualizer.static_html()`` returns (the meshcat viewer's JavaScript inlined). The arm is drawn
with the Panda's collision meshes (small STL files from example-robot-data, embedded), the
drumstick as a cylinder, the drums as cylinders with their heads at the contact planes.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin
import umsgpack

with warnings.catch_warnings():
    # meshcat imports pyzmq's deprecated zmq.eventloop.ioloop for its server, which is not used here
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
    import meshcat.geometry as mg
    from meshcat.animation import Animation
    from meshcat.servers.tree import SceneTree, find_node, walk
    from meshcat.servers.zmqserver import VIEWER_ROOT, create_command

from .drums import Drum
from .model import GRIP_FRAME, Arm

_COMMANDS = {"set_object", "set_transform", "set_property", "set_animation", "delete"}


class _RecordingWindow:
    """Stands in for meshcat's ViewerWindow: keeps the scene tree instead of sending it over ZMQ."""

    def __init__(self) -> None:
        self.tree = SceneTree()

    def send(self, command) -> None:
        data = command.lower()
        kind = data["type"]
        if kind not in _COMMANDS:
            return
        path = [p for p in data["path"].split("/") if p]
        packed = umsgpack.packb(data)
        node = find_node(self.tree, path)
        if kind == "set_object":
            node.object = packed
            node.properties = []
        elif kind == "set_transform":
            node.transform = packed
        elif kind == "set_property":
            node.properties.append(packed)
        elif kind == "set_animation":
            node.animation = packed
        elif kind == "delete" and path:
            parent = find_node(self.tree, path[:-1])
            if path[-1] in parent:
                del parent[path[-1]]

    def get_scene(self) -> str:
        """The static page, as meshcat's server builds it for ``static_html()``."""
        commands = []
        for node in walk(self.tree):
            if node.object is not None:
                commands.append(create_command(node.object))
            for p in node.properties:
                commands.append(create_command(p))
            if node.transform is not None:
                commands.append(create_command(node.transform))
            if node.animation is not None:
                commands.append(create_command(node.animation))
        js = Path(os.path.join(VIEWER_ROOT, "main.min.js")).read_text(encoding="utf-8")
        return (
            "<!DOCTYPE html>\n<html>\n<head><meta charset=utf-8><title>fjrtune drumming replay</title></head>\n"
            "<body>\n<div id=\"meshcat-pane\"></div>\n<script>\n" + js + "\n</script>\n<script>\n"
            "var viewer = new MeshCat.Viewer(document.getElementById(\"meshcat-pane\"));\n"
            + "".join(commands)
            + "\n</script>\n<style>body {margin: 0;} #meshcat-pane {width: 100vw; height: 100vh; overflow: hidden;}</style>\n"
            "</body>\n</html>\n"
        )


def _panda_collision():
    import example_robot_data

    robot = example_robot_data.load("panda")
    return robot.model, robot.collision_model


def _cylinder_transform(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Pose of a meshcat cylinder (axis y, centred) spanning p0 -> p1."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    y = axis / length if length > 0 else np.array([0.0, 1.0, 0.0])
    ref = np.array([1.0, 0.0, 0.0]) if abs(y[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = np.cross(y, ref)
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    t = np.eye(4)
    t[:3, :3] = np.column_stack([x, y, z])
    t[:3, 3] = 0.5 * (p0 + p1)
    return t


def replay_html(arm: Arm, drums: Sequence[Drum], t_s: np.ndarray, q: np.ndarray, fps: int = 30,
                tip_m: np.ndarray | None = None) -> str:
    """The HTML text of an animated replay of joint trajectory ``q`` (n, 7) sampled at ``t_s``."""
    window = _RecordingWindow()
    vis = meshcat.Visualizer(window=window)
    full, collision = _panda_collision()
    fdata = full.createData()
    gdata = pin.GeometryData(collision)
    names = []
    for g in collision.geometryObjects:
        if not g.meshPath or not os.path.exists(g.meshPath) or not g.meshPath.endswith(".stl"):
            continue
        geom = mg.StlMeshGeometry.from_file(g.meshPath)
        vis["panda"][g.name].set_object(geom, mg.MeshLambertMaterial(color=0xE8E8E8))
        names.append(g.name)
    stick = arm.model.createData()
    vis["panda"]["stick"].set_object(mg.Cylinder(1.0, 0.008), mg.MeshLambertMaterial(color=0x8B5A2B))
    for d in drums:
        shell = 0.8 * d.radius_m
        vis["drums"][d.name].set_object(mg.Cylinder(shell, d.radius_m), mg.MeshLambertMaterial(color=0xC83C32, opacity=0.9))
        vis["drums"][d.name].set_transform(_cylinder_transform(d.centre_m - shell * d.normal, d.centre_m))
    if tip_m is not None:
        pts = np.asarray(tip_m, dtype=float)
        pts = pts[np.all(np.isfinite(pts), axis=1)][::10]
        if pts.shape[0] > 1:
            vis["tip_path"].set_object(mg.Line(mg.PointsGeometry(pts.T.astype(np.float32)),
                                               mg.LineBasicMaterial(color=0x1F5FA8)))
    grip_id = arm.model.getFrameId(GRIP_FRAME)
    step = max(1, int(round(1.0 / (fps * (t_s[1] - t_s[0]))))) if len(t_s) > 1 else 1
    anim = Animation(default_framerate=fps)
    q_full = pin.neutral(full)
    for frame_no, k in enumerate(range(0, len(t_s), step)):
        q_full[:7] = q[k]
        pin.forwardKinematics(full, fdata, q_full)
        pin.updateGeometryPlacements(full, fdata, collision, gdata)
        pin.framesForwardKinematics(arm.model, stick, q[k])
        with anim.at_frame(vis, frame_no) as frame:
            for i, g in enumerate(collision.geometryObjects):
                if g.name in names:
                    frame["panda"][g.name].set_transform(gdata.oMg[i].homogeneous)
            p0 = stick.oMf[grip_id].translation
            p1 = stick.oMf[arm.tip_frame_id].translation
            frame["panda"]["stick"].set_transform(_cylinder_transform(p0, p1) @ np.diag([1.0, np.linalg.norm(p1 - p0), 1.0, 1.0]))
    vis.set_animation(anim, play=True, repetitions=1)
    return vis.static_html()


def write_replay(path: str | Path, arm: Arm, drums: Sequence[Drum], t_s: np.ndarray, q: np.ndarray,
                 tip_m: np.ndarray | None = None) -> None:
    """Write :func:`replay_html` to ``path``."""
    Path(path).write_text(replay_html(arm, drums, t_s, q, tip_m=tip_m), encoding="utf-8")
