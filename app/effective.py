"""A joint's design data on its effective plant: the arm's matrix FRF with the other joints closed.

A joint's own FRF is measured while the other six joints are held by stiff holding loops; on the
arm the tuned loops close together and the joint sees another plant (docs/method.md, "Several joints
together"). With "other joints closed" (the default whenever the tab's matrix data applies to
the arm) the dashboard designs each joint on that effective plant instead:
:func:`fjrtune.solver.multiloop.effective_frf` of the tab's matrix data, the other joints
closed by the set the whole-arm check uses (:mod:`.coupled`): the tab's designs of the other
joints, else the active method's coupled-aware defaults.

A joint the tab runs on a gain schedule closes with its drive's schedule frozen at each matrix
configuration's theta, clamped to its verified range (what the drive runs there, as the whole-arm
check closes it): the joint being designed sees the plant it will run against. Matrix data without
theta close its fixed design instead, and :func:`closing_notes` says so.

The effective FRFs are cached per (matrix, joint, other controllers, a schedule's coefficients and
range included): a slider move changes only the joint's own design, so it finds its data here, and
the same FRF object lets the design cache (:class:`~fjrtune.app.design_service.DesignCache`, keyed
by data identity) answer repeated settings.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from fjrtune.robot.coupled_design import DESIGN_BAND_MIN_HZ, NoMatrixData
from fjrtune.robot.params import N_JOINTS
from fjrtune.solver.controller import Controller
from fjrtune.solver.frf import FRFData
from fjrtune.solver.frf_matrix import FRFMatrixData
from fjrtune.solver.methods import DRIVE_TS_S
from fjrtune.solver.multiloop import effective_frf, loop_responses
from fjrtune.solver.scheduled import ScheduledController

from . import coupled

CACHE_SIZE = 64  # effective FRFs kept (each ~8 configurations x 200 lines: small)


@dataclass(frozen=True)
class ClosedLoops:
    """What joint ``joint``'s effective plant depends on, as the tab had it when it asked.

    Attributes
    ----------
    matrix : FRFMatrixData or None
        The tab's matrix data, in the arm's joint order; None: the bundled one.
    method : str
        The active method: its coupled-aware defaults close the joints the tab has not designed.
    designs : mapping joint -> Controller
        The tab's current discrete controllers of the other joints (a scheduled joint's fixed
        design: what closes it on matrix data without theta).
    schedules : mapping joint -> ScheduledController
        The drive's schedule (in z at the drive's sample time) of each of ``designs``' joints
        that runs one: it closes that joint, frozen at each configuration's theta.
    """

    matrix: FRFMatrixData | None
    method: str
    designs: Mapping[int, Controller] = field(default_factory=dict)
    schedules: Mapping[int, ScheduledController] = field(default_factory=dict)


def other_controllers(joint: int, loops: ClosedLoops, cancel: Any = None,
                      matrix: FRFMatrixData | None = None) -> dict[int, Controller | ScheduledController]:
    """The controllers closing the joints other than ``joint``: the tab's, else the defaults.

    A scheduled joint of the tab closes with its drive's schedule when ``matrix`` (default the
    loops' matrix, None: the bundled one) gives each configuration its theta, else with its fixed
    design (:func:`closing_notes` says so). Waits (cancellable) for the method's defaults when some
    joint needs them and they are not made yet (:func:`.coupled.wait_defaults`).
    """
    others = [k for k in range(1, N_JOINTS + 1) if k != joint]
    missing = [k for k in others if k not in loops.designs]
    defaults = coupled.wait_defaults(loops.method, cancel) if missing else {}
    out = {k: loops.designs[k] if k in loops.designs else defaults[k] for k in others}
    scheduled = [k for k in others if k in loops.designs and k in loops.schedules]
    if scheduled and not coupled.configs_without_theta(_matrix_of(loops, matrix)):
        out.update({k: loops.schedules[k] for k in scheduled})
    return out


def _matrix_of(loops: ClosedLoops, matrix: FRFMatrixData | None = None) -> FRFMatrixData:
    if matrix is not None:
        return matrix
    return loops.matrix if loops.matrix is not None else coupled.bundled_matrix()


def closing_notes(joint: int, loops: ClosedLoops, matrix: FRFMatrixData | None = None) -> list[str]:
    """One line per scheduled joint closed with its fixed design instead of its schedule, because
    the matrix data (default the loops', None: the bundled one) carry no theta; empty otherwise."""
    scheduled = sorted(k for k in loops.schedules if k != joint and k in loops.designs)
    if not scheduled:
        return []
    where = coupled.configs_without_theta(_matrix_of(loops, matrix))
    if not where:
        return []
    return [f"joint {k} closed with its fixed design, not its schedule: the matrix data carry no theta (none on {where}); "
            f"give each configuration a '# theta.<config>:' line of the 7 joints' values (docs/formats.md)" for k in scheduled]


def _controller_key(c: Controller | ScheduledController) -> tuple:
    if isinstance(c, ScheduledController):  # another schedule (or verified range) is another plant
        return ("scheduled", tuple(np.asarray(t, float).tobytes() for t in c.num),
                tuple(np.asarray(t, float).tobytes() for t in c.den), float(c.center), float(c.scale),
                tuple(float(v) for v in c.theta_range), float(c.ts_s or 0.0))
    return (np.asarray(c.num, float).tobytes(), np.asarray(c.den, float).tobytes(), float(c.ts_s or 0.0))


_CACHE: OrderedDict[tuple, tuple[FRFMatrixData, FRFData]] = OrderedDict()
_CACHE_LOCK = threading.Lock()


def effective_data(matrix: FRFMatrixData, joint: int, others: Mapping[int, Controller | ScheduledController]) -> FRFData:
    """Joint ``joint``'s effective FRF on ``matrix`` with ``others`` closed (cached); a scheduled
    one frozen at each configuration's theta (:func:`fjrtune.solver.multiloop.loop_responses`).

    The design band starts at :data:`fjrtune.robot.coupled_design.DESIGN_BAND_MIN_HZ` (0.5 Hz),
    as for the arm's defaults: a closed loop has a slow pole next to a low controller zero, and
    the synthesis keeps its zeros inside the data it is given. Each configuration's pose (from the
    matrix data) is in the metadata as ``pose.<name>``, so the 3D view can show it.

    Raises
    ------
    NoMatrixData
        When ``joint`` is not one of the matrix data's joints.
    ValueError
        When ``others`` lacks one of the other joints, or holds a schedule and a configuration of
        ``matrix`` has no theta.
    """
    joints = range(1, matrix.size + 1)
    if joint not in joints:
        raise NoMatrixData(f"joint {joint} is not in the arm's matrix data (joints 1..{matrix.size})")
    missing = [k for k in joints if k != joint and k not in others]
    if missing:
        raise ValueError(f"joint {joint}'s effective plant needs controllers for joints {missing}")
    key = (id(matrix), joint, tuple((k, _controller_key(others[k])) for k in sorted(others) if k != joint))
    with _CACHE_LOCK:
        found = _CACHE.get(key)
        if found is not None and found[0] is matrix:
            _CACHE.move_to_end(key)
            return found[1]
    # the joint's own column stays zero: its loop is the one left open
    c = loop_responses(matrix, {k: others[k] for k in joints if k != joint})
    frf = effective_frf(matrix, joint, c, DESIGN_BAND_MIN_HZ, DRIVE_TS_S, with_poses=True)
    with _CACHE_LOCK:
        _CACHE[key] = (matrix, frf)  # the entry keeps the matrix alive, so its id stays its own
        _CACHE.move_to_end(key)
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    return frf


def matrix_pose(matrix: FRFMatrixData, name: str) -> np.ndarray | None:
    """The pose (rad) of configuration ``name`` of ``matrix``, or None when it has none or no such
    configuration."""
    for cfg in matrix.configs:
        if cfg.name == name:
            return cfg.pose
    return None


def default_design(joint: int, settings: Any, cancel: Any = None) -> Any:
    """The active method's coupled-aware default design of ``joint``
    (:func:`fjrtune.robot.controllers.design_arm`) when ``settings`` ask for its structure (the
    robot's: order 2, no integrator), waiting (cancellable) for the defaults the first time; else,
    or when the defaults could not be made, None.

    The worker offers it next to the redesign on the effective plant
    (:func:`fjrtune.solver.multiloop.better_on`), as the arm's coupled procedure does in each
    sweep: a baseline's rule does not look at zeta, and on the effective plant the other loops'
    modes look to it like resonances (the heuristic's redesigns of joints 1-4 place their crossover
    below them, at a fraction of the zeta its default reaches carried over).
    """
    from fjrtune.robot.controllers import ROBOT_ORDER, design_arm

    if int(settings.order) != ROBOT_ORDER or settings.integrator:
        return None
    try:
        coupled.wait_defaults(settings.method, cancel)
    except ValueError:
        return None  # the defaults' failure is reported where the other joints need them
    return design_arm(settings.method).designs.get(joint)


def effective_request_frf(joint: int, loops: ClosedLoops, cancel: Any = None) -> FRFData:
    """The design worker's data for ``joint``: its effective FRF with the other joints closed.

    Raises
    ------
    NoMatrixData
        When no matrix data applies to the arm.
    fjrtune.solver.cancel.Cancelled
        When ``cancel`` is set while it waits for the defaults.
    """
    matrix = _matrix_of(loops)
    return effective_data(matrix, joint, other_controllers(joint, loops, cancel, matrix))

