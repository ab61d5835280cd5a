"""The 3D view: the Panda through Pinocchio's own viser visualizer, and the drums.

One :class:`RobotScene` per browser client draws into that client's scene, so every tab shows
its own pose. The Pinocchio model (7 arm joints, fingers locked) is loaded once and shared
read-only; each scene has its own ``pinocchio.Data``.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

if TYPE_CHECKING:
    from fjrtune.robot.drums import Drum


@dataclass(frozen=True)
class PandaModels:
    """The reduced Panda: kinematic model, visual and collision geometry, and a neutral pose."""

    model: Any
    visual_model: Any
    collision_model: Any
    q_neutral: np.ndarray


@functools.lru_cache(maxsize=1)
def load_panda() -> PandaModels:
    """The Panda of ``example_robot_data`` reduced to its 7 arm joints (fingers locked).

    The same reduction as the simulator's arm (``fjrtune.robot.model``), here with the visual
    and collision geometry, which the simulator does not need.
    """
    import pinocchio as pin

    import example_robot_data

    robot = example_robot_data.load("panda")
    lock = [robot.model.getJointId(n) for n in robot.model.names if "finger" in n]
    model, (visual, collision) = pin.buildReducedModel(robot.model, [robot.visual_model, robot.collision_model], lock, robot.q0)
    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    return PandaModels(model, visual, collision, q0)


def load_drums() -> tuple:
    """The bundled drum layout (``fjrtune.robot.drums``), as the simulator uses it."""
    from fjrtune.robot.drums import load_drums as robot_drums

    return robot_drums()


class _SceneHost:
    """What ``ViserVisualizer`` needs of a viewer: a ``.scene``. Lets it draw into one client's scene."""

    def __init__(self, scene: Any) -> None:
        self.scene = scene


@functools.lru_cache(maxsize=64)
def _mesh_scene(path: str) -> Any:
    """A mesh file loaded once (loading the Panda's .dae files takes seconds)."""
    import trimesh

    return trimesh.load_scene(path)


@functools.lru_cache(maxsize=1)
def _cached_visualizer() -> type:
    """Pinocchio's ViserVisualizer, reading each mesh file once per process."""
    import warnings

    import trimesh

    with warnings.catch_warnings():
        # pinocchio.visualize imports meshcat, which imports zmq.eventloop.ioloop: pyzmq warns
        # that it is deprecated. Nothing here uses meshcat.
        warnings.simplefilter("ignore", DeprecationWarning)
        from pinocchio.visualize import ViserVisualizer

    class CachedViserVisualizer(ViserVisualizer):
        def _add_mesh_from_path(self, name, mesh_path, color, scale):
            from pathlib import Path

            if Path(mesh_path).suffix.lower() == ".dae" or color is None:
                mesh = _mesh_scene(str(mesh_path)).copy()
                mesh.apply_scale(scale)
                return self.viewer.scene.add_mesh_trimesh(name, mesh)
            mesh = trimesh.load_mesh(mesh_path)
            mesh.apply_scale(scale)
            return self.viewer.scene.add_mesh_simple(name, mesh.vertices, mesh.faces, color=color[:3], opacity=color[3])

    return CachedViserVisualizer


class RobotScene:
    """The Panda and the drums in one client's scene.

    Parameters
    ----------
    scene : viser SceneApi
        ``client.scene`` (per tab) or ``server.scene`` (shared).
    robot : PandaModels
    drums : sequence of fjrtune.robot.drums.Drum
        Drawn as a shell below each head, axis along the head's normal.
    """

    def __init__(self, scene: Any, robot: PandaModels, drums: Sequence[Drum] = ()) -> None:
        import trimesh

        self._lock = threading.Lock()
        self.robot = robot
        self.viz = _cached_visualizer()(robot.model, robot.collision_model, robot.visual_model)
        # initViewer insists on a ViserServer; a client's scene is drawn the same way.
        self.viz.viewer = _SceneHost(scene)
        self.viz.frames = {}
        self.viz.loadViewerModel(rootNodeName="/panda")
        scene.add_grid("/ground", width=2.0, height=2.0, cell_size=0.1, plane="xy")
        for drum in drums:
            height = 0.8 * drum.radius_m
            shell = trimesh.creation.cylinder(radius=drum.radius_m, height=height)
            shell.apply_translation([0.0, 0.0, -height / 2])
            scene.add_mesh_simple(
                f"/drums/{drum.name}", shell.vertices, shell.faces, color=(200, 60, 50),
                position=tuple(drum.centre_m), wxyz=_wxyz_z_to(drum.normal), opacity=0.9,
            )
            scene.add_label(f"/drums/{drum.name}/label", drum.name, position=(0.0, 0.0, 0.05))
        self.q = np.array(robot.q_neutral, dtype=float)
        self.show(self.q)

    def show(self, q: np.ndarray) -> None:
        """Place the arm at joint angles ``q`` (7 values, rad)."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.size != self.robot.model.nq:
            raise ValueError(f"pose has {q.size} joint angles, the arm has {self.robot.model.nq}")
        with self._lock:
            self.q = q
            self.viz.display(q)


def _wxyz_z_to(normal: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) turning +z onto ``normal``."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    axis = np.cross([0.0, 0.0, 1.0], n)
    s, c = np.linalg.norm(axis), float(n[2])
    if s < 1e-12:
        return (1.0, 0.0, 0.0, 0.0) if c > 0 else (0.0, 1.0, 0.0, 0.0)
    half = np.arctan2(s, c) / 2
    a = axis / s * np.sin(half)
    return (float(np.cos(half)), float(a[0]), float(a[1]), float(a[2]))


def link_points(robot: PandaModels, qs: np.ndarray) -> np.ndarray:
    """Positions of the joint frames along the arm for each pose (for a stick-figure replay).

    Returns
    -------
    ndarray (T, njoints, 3)
    """
    import pinocchio as pin

    data = robot.model.createData()
    out = np.empty((len(qs), robot.model.njoints, 3))
    for k, q in enumerate(qs):
        pin.forwardKinematics(robot.model, data, np.asarray(q, float))
        for j in range(robot.model.njoints):
            out[k, j] = data.oMi[j].translation
    return out
