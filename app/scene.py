"""The 3D view: the simulator's Panda through Pinocchio's own viser visualizer, and the drums.

One :class:`RobotScene` per browser client draws into that client's scene, so every tab shows
its own pose. The arm is the one the simulator builds (``fjrtune.robot.model.build_arm`` with the
bundled robot parameters: 7 arm joints, fingers locked, the drumstick), with its visual geometry;
it is built once and shared read-only, and each scene has its own ``pinocchio.Data``.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

if TYPE_CHECKING:
    from fjrtune.robot.drums import Drum
    from fjrtune.robot.model import Arm


@dataclass(frozen=True)
class PandaModels:
    """The simulator's arm as the 3D view draws it, and the pose shown before any run.

    Attributes
    ----------
    arm : fjrtune.robot.model.Arm
        Kinematic model with the drumstick, and its visual and collision geometry.
    q_neutral : ndarray (7,)
        Link angles (rad) shown when the view opens.
    """

    arm: Arm
    q_neutral: np.ndarray

    @property
    def model(self) -> Any:
        """The ``pinocchio.Model`` (the same object as ``arm.model``)."""
        return self.arm.model

    @property
    def visual_model(self) -> Any:
        return self.arm.visual_model

    @property
    def collision_model(self) -> Any:
        return self.arm.collision_model


@functools.lru_cache(maxsize=1)
def load_panda() -> PandaModels:
    """The arm the drumming simulation uses: ``build_arm`` with the bundled robot parameters.

    Returns
    -------
    PandaModels
        Loaded once per process (the Panda's meshes are parsed on first use).
    """
    from fjrtune.robot.model import build_arm
    from fjrtune.robot.params import load_params

    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    return PandaModels(build_arm(load_params()), q0)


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
