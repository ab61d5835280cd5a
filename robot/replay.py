"""A standalone replay of drumming runs: meshcat's static HTML, opened without a server.

The scene is built with meshcat's own ``Visualizer``, commands and animation, recorded by an
in-process window instead of meshcat's ZMQ server, and written as a static page like the one
``Visualizer.static_html()`` returns (the meshcat viewer's JavaScript inlined), with a title bar
and the commands replayed in order.

The arm is the simulator's own :class:`~fjrtune.robot.model.Arm`: its collision geometry (the
Panda's small STL meshes, embedded, and the drumstick cylinder) placed by Pinocchio at every
frame; the drums are cylinders with their heads at the contact planes.

Several runs are shown side by side, one arm and drum set per run, ``RUN_SPACING_M`` apart along
+y, all on one timeline: the tracking errors are millirad, so arms drawn on top of each other
would hide one another.
"""

from __future__ import annotations

import base64
import html
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import coal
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
    from meshcat.servers.zmqserver import VIEWER_ROOT

from .drums import Drum
from .model import STICK_GEOMETRY, Arm

TITLE = "fjrtune drumming replay"
# Between the bases of neighbouring runs' arms (m): the bundled drums span y from -0.5 to 0.46 m,
# so the next run's drums start 0.6 m beyond this run's.
RUN_SPACING_M = 1.6
# Every TIP_PATH_STEP-th sample of the tip is drawn as a line (10 ms at 1 kHz: smooth strikes).
TIP_PATH_STEP = 10
_LINK_GREY = 0xE8E8E8
_COMMANDS = {"set_object", "set_transform", "set_property", "set_animation", "delete"}
# meshcat's cylinder runs along its y axis, coal's along z: turn y onto z
_Y_TO_Z = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
_MESH_FILES = {".stl": mg.StlMeshGeometry, ".obj": mg.ObjMeshGeometry, ".dae": mg.DaeMeshGeometry}


@dataclass(frozen=True)
class ReplayRun:
    """One run to animate.

    Attributes
    ----------
    label : str
        Shown in the legend and as the run's node in the viewer's scene tree.
    q : ndarray (n, 7)
        Link angles (rad) at the replay's sample times.
    color : int
        0xRRGGBB of the run's links, its legend swatch and its tip path.
    tip_m : ndarray (n, 3), optional
        Tip positions to draw as the run's path; by default the forward kinematics of ``q``.
    """

    label: str
    q: np.ndarray
    color: int = _LINK_GREY
    tip_m: np.ndarray | None = None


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

    def commands(self) -> str:
        """The viewer's JavaScript calls that rebuild the scene, one after the other.

        meshcat's ``static_html()`` starts one ``fetch()`` per command at once, the animation
        (kept at the tree's root) first, and handles each as it resolves. The viewer binds an
        animation to the objects present when it is handled, and ``set_object`` replaces them,
        so the page relies on an order nothing guarantees (Chromium happens to keep it). Here
        the fetches are chained, and the animation comes after every object.
        """
        scene, animations = [], []
        for node in walk(self.tree):
            if node.object is not None:
                scene.append(node.object)
            scene.extend(node.properties)
            if node.transform is not None:
                scene.append(node.transform)
            if node.animation is not None:
                animations.append(node.animation)
        steps = [
            'fjrtune_replay = fjrtune_replay.then(() => fetch("data:application/octet-binary;base64,'
            + base64.b64encode(packed).decode("ascii")
            + '")).then(res => res.arrayBuffer()).then(buffer => viewer.handle_command_bytearray(new Uint8Array(buffer)));\n'
            for packed in scene + animations
        ]
        return "var fjrtune_replay = Promise.resolve();\n" + "".join(steps)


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


def _rgb(color: np.ndarray) -> int:
    r, g, b = (int(round(255 * float(np.clip(c, 0.0, 1.0)))) for c in color[:3])
    return (r << 16) | (g << 8) | b


def _meshcat_object(g: pin.GeometryObject, link_color: int) -> tuple[mg.Geometry, mg.Material, np.ndarray]:
    """meshcat geometry, material and the transform from the geometry object's frame to it."""
    geom = g.geometry
    scale = np.diag([*np.asarray(g.meshScale, dtype=float), 1.0])
    if g.name == STICK_GEOMETRY:
        # the stick keeps its own colour in every run: it is what strikes the drums
        material = mg.MeshLambertMaterial(color=_rgb(g.meshColor))
    else:
        material = mg.MeshLambertMaterial(color=link_color)
    if isinstance(geom, coal.Cylinder):
        return mg.Cylinder(2 * geom.halfLength, geom.radius), material, _Y_TO_Z
    if isinstance(geom, coal.Box):
        return mg.Box(2 * np.asarray(geom.halfSide)), material, np.eye(4)
    if isinstance(geom, coal.Sphere):
        return mg.Sphere(geom.radius), material, np.eye(4)
    kind = _MESH_FILES.get(Path(g.meshPath).suffix.lower()) if g.meshPath else None
    if kind is None or not os.path.exists(g.meshPath):
        raise ValueError(f"geometry '{g.name}': cannot draw {type(geom).__name__} from mesh file '{g.meshPath}'")
    return kind.from_file(g.meshPath), material, scale


def _frame_indices(t_s: np.ndarray, fps: float) -> np.ndarray:
    """Samples shown as animation frames: about ``fps`` per second of ``t_s``."""
    step = max(1, int(round(1.0 / (fps * (t_s[1] - t_s[0]))))) if t_s.size > 1 else 1
    return np.arange(0, t_s.size, step)


def _tip_path(arm: Arm, data: pin.Data, run: ReplayRun) -> np.ndarray:
    if run.tip_m is not None:
        pts = np.asarray(run.tip_m, dtype=float)[::TIP_PATH_STEP]
    else:
        pts = np.empty((len(range(0, len(run.q), TIP_PATH_STEP)), 3))
        for i, q in enumerate(run.q[::TIP_PATH_STEP]):
            pin.forwardKinematics(arm.model, data, q)
            pts[i] = pin.updateFramePlacement(arm.model, data, arm.tip_frame_id).translation
    return pts[np.all(np.isfinite(pts), axis=1)]


def _node_name(label: str) -> str:
    """A run's scene-tree node: its label without the path separator."""
    return label.replace("/", "_") or "run"


def replay_scene(arm: Arm, drums: Sequence[Drum], t_s: np.ndarray, runs: Sequence[ReplayRun],
                 fps: float = 30) -> str:
    """The meshcat viewer's JavaScript commands that build and animate ``runs`` side by side.

    Parameters
    ----------
    arm : Arm
        The simulated arm; its ``collision_model`` (with the drumstick) is drawn.
    drums : sequence of Drum
        Drawn with every run.
    t_s : ndarray (n,)
        Sample times shared by the runs.
    runs : sequence of ReplayRun
        Run ``k`` is drawn ``k * RUN_SPACING_M`` along +y (the first at the origin).
    fps : float
        Animation frames per second; ``t_s`` is subsampled to it.

    Returns
    -------
    str
        Calls on a ``viewer`` (``MeshCat.Viewer``) variable, for a ``<script>``.

    Raises
    ------
    ValueError
        If there is no run, the run labels repeat, or a run's ``q`` does not match ``t_s``.
    """
    t_s = np.asarray(t_s, dtype=float)
    if not runs:
        raise ValueError("no run to replay")
    names = [_node_name(r.label) for r in runs]
    if len(set(names)) != len(names):
        raise ValueError(f"replay run labels must differ, got {[r.label for r in runs]}")
    qs = [np.asarray(r.q, dtype=float) for r in runs]
    for r, q in zip(runs, qs):
        if q.shape != (t_s.size, arm.model.nq):
            raise ValueError(f"replay run '{r.label}': q has shape {q.shape}, expected ({t_s.size}, {arm.model.nq})")
    window = _RecordingWindow()
    vis = meshcat.Visualizer(window=window)
    geometry = arm.collision_model
    data = arm.model.createData()
    gdata = pin.GeometryData(geometry)
    local = []
    for k, (run, name) in enumerate(zip(runs, names)):
        root = vis[name]
        root.set_transform(pin.SE3(np.eye(3), np.array([0.0, k * RUN_SPACING_M, 0.0])).homogeneous)
        for g in geometry.geometryObjects:
            obj, material, to_geom = _meshcat_object(g, run.color)
            root["panda"][g.name].set_object(obj, material)
            if k == 0:
                local.append(to_geom)
        for d in drums:
            shell = 0.8 * d.radius_m
            root["drums"][d.name].set_object(mg.Cylinder(shell, d.radius_m),
                                             mg.MeshLambertMaterial(color=0xC83C32, opacity=0.9))
            root["drums"][d.name].set_transform(_cylinder_transform(d.centre_m - shell * d.normal, d.centre_m))
        pts = _tip_path(arm, data, run)
        if pts.shape[0] > 1:
            root["tip_path"].set_object(mg.Line(mg.PointsGeometry(pts.T.astype(np.float32)),
                                                mg.LineBasicMaterial(color=run.color)))
    anim = Animation(default_framerate=fps)
    for frame_no, i in enumerate(_frame_indices(t_s, fps)):
        with anim.at_frame(vis, frame_no) as frame:
            for name, q in zip(names, qs):
                pin.forwardKinematics(arm.model, data, q[i])
                pin.updateGeometryPlacements(arm.model, data, geometry, gdata)
                for j, g in enumerate(geometry.geometryObjects):
                    frame[name]["panda"][g.name].set_transform(gdata.oMg[j].homogeneous @ local[j])
    vis.set_animation(anim, play=True, repetitions=1)
    # the camera looks from +x (in front of the arms) at the middle of the row, so that run 0 is
    # on the left; meshcat's camera node is y-up: world (x, y, z) is (x, z, -y) there
    middle = np.array([0.3, 0.5 * (len(runs) - 1) * RUN_SPACING_M, 0.3])
    vis["/Cameras/default"].set_transform(pin.SE3(np.eye(3), middle).homogeneous)
    vis["/Cameras/default/rotated/<object>"].set_property("position", [1.6 + 0.7 * (len(runs) - 1), 0.9, 0.0])
    return window.commands()


def replay_page(scene_js: str, legend_html: str = "", footer_html: str = "", title: str = TITLE) -> str:
    """A standalone HTML page: a title bar, the meshcat viewer running ``scene_js``, a footer.

    Parameters
    ----------
    scene_js : str
        From :func:`replay_scene`.
    legend_html, footer_html : str
        HTML after the title and below the viewer (inserted as given).
    title : str
        Plain text, escaped here.
    """
    js = Path(os.path.join(VIEWER_ROOT, "main.min.js")).read_text(encoding="utf-8")
    head = html.escape(title)
    return (
        f"<!DOCTYPE html>\n<html>\n<head><meta charset=utf-8><title>{head}</title>\n"
        "<style>body {margin: 0; font-family: sans-serif;} #fjrtune-title {padding: 6px 12px; font-size: 14px;}\n"
        "#meshcat-pane {position: relative; width: 100%; height: calc(100vh - 34px); overflow: hidden;}</style>\n"
        f"</head>\n<body>\n<div id=\"fjrtune-title\"><b>{head}</b> {legend_html}</div>\n"
        "<div id=\"meshcat-pane\"></div>\n"
        f"{footer_html}\n<script>\n{js}\n</script>\n<script>\n"
        "var viewer = new MeshCat.Viewer(document.getElementById(\"meshcat-pane\"));\n"
        f"{scene_js}\n</script>\n</body>\n</html>\n"
    )


def legend_html(runs: Sequence[ReplayRun]) -> str:
    """The runs' colours and places, left to right as the replay's camera shows them (none for
    a single run), and where the viewer's controls are."""
    items = []
    for k, run in enumerate(runs if len(runs) > 1 else ()):
        where = "left" if k == 0 else f"{k * RUN_SPACING_M:g} m to the right"
        items.append(f"<span style='margin-left:14px'><span style='display:inline-block;width:10px;height:10px;"
                     f"background:#{run.color:06x};border:1px solid #888'></span> {html.escape(run.label)} ({where})</span>")
    help_text = ("<span style='margin-left:14px;color:#666'>Open Controls: Animations plays or scrubs; "
                 "Scene &gt; meshcat hides a run.</span>")
    return "".join(items) + help_text


def replay_html(arm: Arm, drums: Sequence[Drum], t_s: np.ndarray, q: np.ndarray, fps: int = 30,
                tip_m: np.ndarray | None = None) -> str:
    """The HTML text of an animated replay of one joint trajectory ``q`` (n, 7) sampled at ``t_s``.

    Parameters
    ----------
    arm : Arm
        The arm that was simulated (drawn with its drumstick).
    drums : sequence of Drum
    t_s : ndarray (n,)
    q : ndarray (n, 7)
        Link angles, rad.
    fps : int
        Animation frames per second.
    tip_m : ndarray (n, 3), optional
        The simulated tip positions, drawn as a line (default: from ``q``).
    """
    runs = [ReplayRun("arm", q, tip_m=tip_m)]
    return replay_page(replay_scene(arm, drums, t_s, runs, fps), legend_html(runs))


def write_replay(path: str | Path, arm: Arm, drums: Sequence[Drum], t_s: np.ndarray, q: np.ndarray,
                 tip_m: np.ndarray | None = None) -> None:
    """Write :func:`replay_html` to ``path``."""
    Path(path).write_text(replay_html(arm, drums, t_s, q, tip_m=tip_m), encoding="utf-8")
