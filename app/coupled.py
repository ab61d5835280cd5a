"""The whole arm in the dashboard: a tab's joint designs closed together on matrix FRF data.

A tab tunes one joint at a time on that joint's FRF, measured while the other joints were held by
other loops; on the arm all seven loops close together and each joint sees its effective plant
(docs/method.md, "Several joints together"). After every design a tab checks its *current set*:

- the joints it has designed, as they are on its screen (each design's discrete controller);
- every other joint: the coupled-aware default of the active method
  (:func:`fjrtune.robot.controllers.design_arm`, made once per process and shared by all tabs);

with :func:`fjrtune.solver.multiloop.check_controllers` on the tab's matrix data (the bundled
``static_data/frf/matrix.csv`` unless the tab uploaded another). The others are not redesigned
around the tab's joints here: that takes 10-40 s per change, while the check takes a fraction of
a second, and the set checked is the set the drumming preview runs (:mod:`.preview`), so the
verdict describes what the preview shows.

A joint the tab runs a schedule on is closed with its drive's schedule frozen at each
configuration's theta for that joint (the controller the drive runs at that pose,
:func:`fjrtune.solver.multiloop.frozen_controllers`); matrix data without theta cannot freeze it,
and the check closes that joint with its fixed design and says so (:class:`ScheduleUse`). The
drumming preview runs a scheduled joint's drive schedule (:mod:`.preview`).
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from fjrtune.robot.coupled_design import MIN_DECAY_1_S, NoMatrixData, arm_matrix
from fjrtune.robot.params import N_JOINTS
from fjrtune.solver.cancel import raise_if_cancelled
from fjrtune.solver.controller import Controller
from fjrtune.solver.coupled import CoupledCheck
from fjrtune.solver.frf import MAX_FRF_BYTES
from fjrtune.solver.frf_matrix import FRFMatrixData
from fjrtune.solver.limits import check_design_size
from fjrtune.solver.multiloop import check_controllers, matrix_thetas
from fjrtune.solver.scheduled import ScheduledController

from .datasets import is_bundled
from .markup import literal

# How long the tab's worker waits at a time for another tab's first design of the defaults before
# it looks at its cancel token again.
_LOCK_POLL_S = 0.2


# The header row as the parsers find it (solver.frf._read_preamble): the first line, after any
# blank and '#' lines, that is neither. Searched after "\n" with every "\r" made "\n" (the
# parsers' lines end at \n, \r or \r\n): a literal first character keeps the search fast even
# through 20 MiB of comments.
_HEADER_LINE = re.compile(r"\n[^\S\n]*([^#\s][^\n]*)")


def is_matrix_csv(content: bytes, max_bytes: int = MAX_FRF_BYTES) -> bool:
    """True when an uploaded CSV's header row is the FRF matrix layout (has ``output`` and ``input``
    columns, ``config,freq_hz,output,input,re,im``); single-joint FRF files have neither.

    The header is looked for past any number of comment lines, within the upload limit
    (``max_bytes``; a larger file is refused by either parser for its size).
    """
    text = bytes(content[:max_bytes]).decode("utf-8", errors="replace").lstrip("\ufeff")
    found = _HEADER_LINE.search("\n" + text.replace("\r", "\n"))
    if found is None:
        return False
    columns = {c.strip().strip('"').lower() for c in found.group(1).split(",")}
    return {"output", "input"} <= columns


def read_matrix_upload(filename: str, content: bytes, max_bytes: int = MAX_FRF_BYTES) -> FRFMatrixData:
    """Validate and parse an uploaded FRF matrix CSV for the arm.

    Parameters
    ----------
    filename : str
        The name the browser gave; it becomes the data's source.
    content : bytes
    max_bytes : int
        Size limit, checked before parsing.

    Returns
    -------
    FRFMatrixData
        In the arm's joint order (:func:`fjrtune.robot.coupled_design.arm_matrix`).

    Raises
    ------
    ValueError
        Naming the file, and the line and problem of a malformed file
        (:meth:`FRFMatrixData.from_text`), a size over the limits (bytes, and the design limits of
        :func:`fjrtune.solver.limits.check_design_size`), or joints that are not the arm's
        (:class:`NoMatrixData`).
    """
    name = filename or "matrix.csv"
    if len(content) == 0:
        raise ValueError(f"FRF matrix file '{name}': the file is empty")
    matrix = FRFMatrixData.from_text(content, source=name, max_bytes=max_bytes)  # refuses it over max_bytes
    # The designs with the other joints closed run on this data's configurations and lines, so it
    # meets the design limits of single-joint data (configurations, points per configuration and
    # in all, frequency range): refused here, the previous matrix data stays the tab's.
    check_design_size(matrix)
    return arm_matrix(matrix)


_BUNDLED: list = []  # [FRFMatrixData or the reason there is none], loaded once per process
_BUNDLED_LOCK = threading.Lock()


def bundled_matrix() -> FRFMatrixData:
    """The bundled matrix data (:func:`fjrtune.robot.coupled_design.default_matrix`), read once per process.

    Raises
    ------
    NoMatrixData
        When it cannot be had (the reason in words).
    """
    with _BUNDLED_LOCK:
        if not _BUNDLED:
            try:
                from fjrtune.robot.coupled_design import default_matrix

                _BUNDLED.append(default_matrix())
            except (ImportError, OSError, ValueError) as exc:
                _BUNDLED.append(f"no bundled matrix data ({exc})")
        found = _BUNDLED[0]
    if isinstance(found, str):
        raise NoMatrixData(found)
    return found


_DEFAULTS_LOCK = threading.Lock()
_READY: set[str] = set()  # methods whose defaults default_controllers has made in this process


@dataclass(frozen=True)
class DefaultsProgress:
    """How far the design of ``method``'s defaults is: its last step as
    :func:`fjrtune.robot.controllers.design_arm` told it.

    Attributes
    ----------
    method : str
    what : str
        The step, e.g. ``"joints designed on their bundled FRFs"``.
    done, total : int or None
        ``done`` of ``total``; None for a line of its own (how the loop closing starts, how it ended).
    """

    method: str
    what: str
    done: int | None = None
    total: int | None = None

    def text(self) -> str:
        """The step in words, e.g. "designing the arm's default controllers (fjrtune, once per
        server): joints designed on their bundled FRFs, 4 of 7"."""
        count = f", {self.done} of {self.total}" if self.done is not None and self.total is not None else ""
        return f"designing the arm's default controllers ({self.method}, once per server): {self.what}{count}"


_PROGRESS: dict[str, DefaultsProgress] = {}  # each method's last step while its defaults are made
_WATCHERS: dict[str, list[Callable[[str], None]]] = {}  # told each step, until the defaults are made
_PROGRESS_LOCK = threading.Lock()


def defaults_text(method: str) -> str:
    """What a tab says while it waits for ``method``'s defaults: what is being done and how far
    (:class:`DefaultsProgress`), or that they are starting or done."""
    if method in _READY:
        return f"the arm's default controllers ({method}) are designed"
    with _PROGRESS_LOCK:
        step = _PROGRESS.get(method)
    if step is None:
        return f"designing the arm's default controllers ({method}, once per server: 10-40 s): starting"
    return step.text()


def watch_defaults(method: str, callback: Callable[[str], None]) -> Callable[[], None]:
    """Call ``callback(text)`` (:func:`defaults_text`) after each step of ``method``'s defaults and
    once when they are made or failed; then the watch ends by itself (at once when they are made
    already: no call then).

    ``callback`` runs in the thread designing the defaults, which every tab waits for: it must
    hand the text on and return at once. Returns a function that ends the watch sooner.
    """
    with _PROGRESS_LOCK:
        if method in _READY:  # made: no step will come (_READY is set before the last _tell)
            return lambda: None
        _WATCHERS.setdefault(method, []).append(callback)

    def stop() -> None:
        with _PROGRESS_LOCK:
            watchers = _WATCHERS.get(method, [])
            if callback in watchers:
                watchers.remove(callback)

    return stop


def _tell(method: str, last: bool = False) -> None:
    """Hand :func:`defaults_text` to ``method``'s watchers; with ``last``, the watch ends."""
    with _PROGRESS_LOCK:
        watchers = list(_WATCHERS.get(method, ()))
        if last:
            _WATCHERS.pop(method, None)
            _PROGRESS.pop(method, None)
    text = defaults_text(method) if not last or method in _READY else (
        f"the design of the arm's default controllers ({method}) failed")
    for callback in watchers:
        try:
            callback(text)
        except Exception:  # noqa: BLE001 - a tab's watcher must not stop the design every tab needs
            import traceback

            traceback.print_exc()


def _record(method: str):
    """The ``progress`` callback of ``method``'s defaults (design_arm's protocol): each step kept
    for :func:`defaults_text` and told to the watchers."""

    def progress(what: str, done: int | None = None, total: int | None = None) -> None:
        with _PROGRESS_LOCK:
            _PROGRESS[method] = DefaultsProgress(method, what, done, total)
        _tell(method)

    return progress


def default_controllers(method: str, cancel: Any = None) -> dict[int, Controller]:
    """The arm's coupled-aware default controllers by ``method`` (joint -> discrete Controller).

    :func:`fjrtune.robot.controllers.design_arm` caches them per process; the lock makes tabs
    that ask at once wait for one design instead of each making its own (10-40 s on 2 cores),
    and the wait ends with :class:`~fjrtune.solver.cancel.Cancelled` when ``cancel`` is set.
    While they are designed, :func:`defaults_text` says how far they are.
    """
    from fjrtune.robot.controllers import design_arm

    while not _DEFAULTS_LOCK.acquire(timeout=_LOCK_POLL_S):
        raise_if_cancelled(cancel)
    try:
        raise_if_cancelled(cancel)
        made = method in _READY
        try:
            controllers = dict(design_arm(method, progress=None if made else _record(method)).controllers)
            _READY.add(method)
        finally:
            if not made:
                _tell(method, last=True)
        return controllers
    finally:
        _DEFAULTS_LOCK.release()


def warm_up(method: str) -> None:
    """Read the bundled matrix and start making ``method``'s defaults (the server does this at
    start, :func:`start_defaults`); a failure is left for the first design or check to report."""
    try:
        bundled_matrix()
    except ValueError:
        pass
    start_defaults(method)


_STARTED: dict[str, threading.Thread] = {}  # the thread making each method's defaults
_FAILED: dict[str, str] = {}  # why a method's defaults could not be made
_START_LOCK = threading.Lock()


def start_defaults(method: str) -> None:
    """Make ``method``'s defaults in a thread of their own, unless made or under way.

    A design worker that waits for them (:func:`wait_defaults`) stays cancellable: the 10-40 s
    design runs outside it, and a withdrawn request does not withdraw what the next one needs.
    """
    with _START_LOCK:
        running = _STARTED.get(method)
        if method in _READY or (running is not None and running.is_alive()):
            return
        _FAILED.pop(method, None)
        thread = threading.Thread(target=_make_defaults, args=(method,), name=f"fjrtune-defaults-{method}", daemon=True)
        _STARTED[method] = thread
        thread.start()


def _make_defaults(method: str) -> None:
    try:
        default_controllers(method)
    except Exception as exc:  # noqa: BLE001 - reported to whoever waits for them
        _FAILED[method] = f"{type(exc).__name__}: {exc}" if not isinstance(exc, ValueError) else str(exc)


def wait_defaults(method: str, cancel: Any = None) -> dict[int, Controller]:
    """``method``'s coupled-aware defaults, waiting for them when they are not made yet.

    Starts them (:func:`start_defaults`) if nobody has, and looks at ``cancel`` every
    ``_LOCK_POLL_S`` while it waits.

    Raises
    ------
    ValueError
        When they could not be designed (the reason).
    fjrtune.solver.cancel.Cancelled
        When ``cancel`` is set while it waits.
    """
    from fjrtune.robot.controllers import design_arm

    if method not in _READY:
        start_defaults(method)  # once per wait: a failure is tried again by the next request only
    while method not in _READY:
        raise_if_cancelled(cancel)
        with _START_LOCK:
            thread = _STARTED[method]
        if not thread.is_alive() and method not in _READY:
            raise ValueError(f"the {method} coupled-aware designs of the other joints failed: "
                             f"{_FAILED.get(method, 'no reason given')}")
        thread.join(_LOCK_POLL_S)
    raise_if_cancelled(cancel)
    # made in this process: design_arm returns its cache at once (no lock: another method's
    # design may hold it for 40 s)
    return dict(design_arm(method).controllers)


def defaults_ready(method: str) -> bool:
    """True when :func:`default_controllers` of ``method`` returns at once (made in this process)."""
    return method in _READY


class NotChecked(NoMatrixData):
    """No matrix data applies to the tab's set: the user's own data for some joint, and only the
    bundled Panda's matrix."""


def own_data(datasets: Mapping[int, Any], settings: Mapping[int, Any]) -> dict[int, str]:
    """The joints a tab tunes on the user's own data: data that is not the bundled arm's
    (:func:`~fjrtune.app.datasets.is_bundled`: uploaded, or given with ``--frf``) and designed as
    measured (``settings[j].closed`` off); joint -> the data's file name.

    A joint designed on its effective plant is not among them: that plant is the matrix data's.
    A joint not designed yet counts too: the check would close it with the Panda's default.
    """
    return {j: frf.source or "uploaded data" for j, frf in sorted(datasets.items())
            if not is_bundled(frf) and not settings[j].closed}


def not_checked_reason(sources: Mapping[int, str]) -> str:
    """Why a set with the user's own joint data is not checked on the bundled matrix, and the fix."""
    joints = ", ".join(f"{j} ({src})" for j, src in sorted(sources.items()))
    which = "joint" if len(sources) == 1 else "joints"
    return (f"your data for {which} {joints} is not the bundled Panda's; upload the matrix FRF of your arm "
            "to check all joints together")


@dataclass(frozen=True)
class CoupledRequest:
    """One whole-arm check for a tab's worker.

    Attributes
    ----------
    matrix : FRFMatrixData or None
        The tab's matrix data, in the arm's joint order; None: the bundled one (:func:`bundled_matrix`).
    joint : int
        The tab's current joint (whose effective loop the tab draws).
    method : str
        The active method: its coupled-aware defaults close the joints the tab has not designed.
    designs : mapping joint -> Design
        The tab's designs (their ``discrete`` controllers are checked).
    specs : mapping joint -> Spec
        The spec of each designed joint (its margin circle); the others get the robot's default.
    sources : mapping joint -> str
        For each joint whose data is the user's, not the bundled arm's, and designed as measured
        (:func:`own_data`): that file. With the bundled matrix data such a set is not checked.
    effective : frozenset of int
        The designed joints whose design was made on their effective plant (other joints closed).
    schedules : mapping joint -> ScheduledDesign
        The designed joints that run a schedule (``DesignOutcome.scheduled`` with a schedule
        found): checked with the drive's schedule (``discrete``) frozen at each configuration's
        theta instead of ``designs[j]``, their fixed design.
    """

    matrix: FRFMatrixData | None
    joint: int
    method: str
    designs: Mapping[int, Any]
    specs: Mapping[int, Any]
    sources: Mapping[int, str] = field(default_factory=dict)
    effective: frozenset = frozenset()
    schedules: Mapping[int, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ScheduleUse:
    """How the check closed a scheduled joint.

    Attributes
    ----------
    joint : int
    frozen : bool
        True: its schedule frozen at each configuration's theta; False: its fixed design (``reason``).
    thetas : tuple of float
        With ``frozen``, per configuration the theta it was frozen at (the matrix data's theta of
        the joint, clamped to the schedule's verified range, as the drive clamps it).
    clamped : tuple of str
        The configurations whose theta lies outside the verified range.
    theta_range : tuple of float
        The schedule's verified range.
    reason, fix : str
        Without ``frozen``: what the data lack and what the check did instead, and what to do.
    """

    joint: int
    frozen: bool
    thetas: tuple = ()
    clamped: tuple = ()
    theta_range: tuple = ()
    reason: str = ""
    fix: str = ""

    def to_dict(self, names: list[str]) -> dict:
        """The ``coupled`` block's entry of the joint (:func:`fjrtune.app.export.checked_set`)."""
        if not self.frozen:
            return {"checked": "fixed design", "reason": self.reason, "fix": self.fix}
        return {"checked": "schedule frozen at each configuration's theta", "theta_range": list(self.theta_range),
                "theta": dict(zip(names, self.thetas)), "clamped": list(self.clamped)}


@dataclass(frozen=True)
class CoupledVerdict:
    """The current set of designs closed together on the matrix data.

    Attributes
    ----------
    request : CoupledRequest
    matrix : FRFMatrixData
    check : CoupledCheck
    controllers : dict joint -> Controller or ScheduledController
        The set that was checked (a scheduled joint's schedule, frozen per configuration).
    seconds : float
    schedules : dict joint -> ScheduleUse
        How each scheduled joint of the request was closed (empty without one).
    """

    request: CoupledRequest
    matrix: FRFMatrixData
    check: CoupledCheck
    controllers: dict[int, Controller | ScheduledController]
    seconds: float
    schedules: dict[int, ScheduleUse] = field(default_factory=dict)

    @property
    def stable(self) -> bool:
        """All loops stable together on every configuration, and each on its effective plant."""
        return self.check.stable

    def loops(self, joint: int) -> list:
        """Joint ``joint``'s loop on its effective plant, per configuration (ConfigAnalysis)."""
        if not 1 <= joint <= N_JOINTS:
            raise ValueError(f"joint {joint} is not one of the arm's joints 1..{N_JOINTS}")
        return [c.loops[joint - 1] for c in self.check.configs]


def run_coupled(request: CoupledRequest, cancel: Any = None) -> CoupledVerdict:
    """The worker's job: the current set of designs checked on the matrix data.

    Raises
    ------
    NoMatrixData
        When the tab has no matrix data for the arm; :class:`NotChecked` when some of its joints
        are the user's own data and the matrix is the bundled Panda's (``request.sources``).
    ValueError
        When the defaults of the method cannot be designed (the synthesis's reason).
    fjrtune.solver.cancel.Cancelled
        When ``cancel`` is set (a newer request, or the tab closed).
    """
    from fjrtune.robot.controllers import robot_spec

    t0 = time.perf_counter()
    joints = range(1, N_JOINTS + 1)
    outside = sorted(set(request.designs) - set(joints))
    if outside:
        raise NoMatrixData(f"the tab's data has joint(s) {', '.join(map(str, outside))}, which the arm's matrix data "
                           "does not have")
    if request.matrix is None and request.sources:
        # the bundled matrix is the Panda's: it says nothing of a joint measured on another robot
        raise NotChecked(not_checked_reason(request.sources))
    matrix = request.matrix if request.matrix is not None else bundled_matrix()
    missing = [j for j in joints if j not in request.designs]
    defaults = default_controllers(request.method, cancel) if missing else {}
    raise_if_cancelled(cancel)
    controllers = {j: request.designs[j].discrete if j in request.designs else defaults[j] for j in joints}
    uses = _schedule_uses(matrix, request)
    controllers.update({j: request.schedules[j].discrete for j, use in uses.items() if use.frozen})
    # without a frozen schedule the set is all fixed controllers: check_controllers' fixed path, as before
    check = check_controllers(matrix, controllers, [request.specs.get(j) or robot_spec(j) for j in joints], cancel)
    return CoupledVerdict(request, matrix, check, controllers, time.perf_counter() - t0, uses)


def _schedule_uses(matrix: FRFMatrixData, request: CoupledRequest) -> dict[int, ScheduleUse]:
    """How each scheduled joint of ``request`` is closed on ``matrix``: frozen at each
    configuration's theta, or (the data carry no theta) its fixed design, with the reason."""
    scheduled = sorted(j for j in request.schedules if j in request.designs)
    if not scheduled:
        return {}
    where = configs_without_theta(matrix)
    if where:
        return {j: ScheduleUse(j, False, reason=f"the matrix data carry no theta for joint {j}: the whole-arm check uses the "
                                                f"fixed design",
                               fix=f"to check joint {j}'s schedule, give each configuration of the matrix data its theta "
                                   f"(none on {where}): a '# theta.<config>:' line of the 7 joints' values (docs/formats.md)")
                for j in scheduled}
    thetas = matrix_thetas(matrix)
    out = {}
    for j in scheduled:
        lo, hi = request.schedules[j].discrete.theta_range
        theta = thetas[:, j - 1]
        outside = (theta < lo) | (theta > hi)
        # clamped as multiloop.frozen_controllers (and the drive) clamp it: the values the check froze at
        out[j] = ScheduleUse(j, True, tuple(float(t) for t in np.clip(theta, lo, hi)),
                             tuple(cfg.name for cfg, o in zip(matrix.configs, outside) if o), (lo, hi))
    return out


def configs_without_theta(matrix: FRFMatrixData) -> str:
    """The matrix data's configurations without theta, where no schedule can be frozen, named for a
    message (the first five, and how many more); "" when every one has its theta."""
    missing = [cfg.name for cfg in matrix.configs if cfg.theta is None]
    return ", ".join(missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")


def schedule_text(verdict: CoupledVerdict) -> str:
    """What the check did with the set's scheduled joints, in plain words ("" without one); the
    fix for data without theta is :func:`schedule_fixes`'."""
    parts = []
    for j, use in sorted(verdict.schedules.items()):
        if not use.frozen:
            parts.append(use.reason)
            continue
        clamped = (f", clamped to its verified range {use.theta_range[0]:.4g}-{use.theta_range[1]:.4g} at "
                   f"{', '.join(use.clamped)}" if use.clamped else "")
        parts.append(f"joint {j}: schedule frozen at each configuration's theta{clamped}")
    return "; ".join(parts)


def schedule_fixes(verdict: CoupledVerdict) -> list[str]:
    """For each scheduled joint the check could not freeze, what to do (empty when none)."""
    return [use.fix for _, use in sorted(verdict.schedules.items()) if not use.frozen]


# --- text ------------------------------------------------------------------------------------


def _joint_list(joints: list[int]) -> str:
    return ", ".join(map(str, joints))


def verdict_html(verdict: CoupledVerdict) -> str:
    """The whole-arm verdict in one line of inline HTML (valid in viser's markdown too); every name
    from a file is escaped with :func:`~.markup.literal`.

    Stable or not on every configuration, the least damped coupled mode (configuration, frequency,
    decay rate, pole radius at the controllers' sample time), and which joints are the tab's.
    """
    check, req = verdict.check, verdict.request
    n = len(check.configs)
    # the scheduled joints' part stays in the head: the one part the status shows unfolded
    scheduled = f"; {literal(schedule_text(verdict))}" if verdict.schedules else ""
    if check.stable:
        head = f"<b>Whole arm: stable</b> on {literal(verdict.matrix.source)} ({n} configurations{scheduled})"
    else:
        bad = [c.name for c in check.configs if not c.stability.stable]
        loops = [j for j in range(1, N_JOINTS + 1) if not all(a.stable for a in verdict.loops(j))]
        parts = []
        if bad:
            parts.append("all loops together unstable or unresolved on " + ", ".join(f"<code>{literal(b)}</code>" for b in bad))
        if loops:
            parts.append(f"joint(s) {_joint_list(loops)} unstable on their effective plants")
        head = (f"<b>Whole arm: UNSTABLE</b> on {literal(verdict.matrix.source)} ({n} configurations{scheduled}): "
                + "; ".join(parts))
    worst = check.least_damped
    if worst is None:
        mode = "least damped mode: none resolved by the data"
    else:
        name, m = worst
        radius = f", |z| = {m.pole_radius(check.ts_s):.5f} at {1.0 / check.ts_s:.4g} Hz" if check.ts_s else ""
        slow = f" (slower than the {MIN_DECAY_1_S:g} 1/s the arm's defaults keep)" if m.decay_1_s < MIN_DECAY_1_S else ""
        mode = (f"least damped mode: <code>{literal(name)}</code> {m.freq_hz:.2f} Hz, decay {m.decay_1_s:.2f} 1/s"
                f"{radius}{slow}")
    tab = sorted(req.designs)
    others = [j for j in range(1, N_JOINTS + 1) if j not in req.designs]
    who = []
    if tab:
        who.append(f"joint(s) {_joint_list(tab)} as designed here")
    if others:
        who.append(f"{_joint_list(others)}: {literal(req.method)} coupled-aware defaults")
    uploaded = "".join(f" · joint {j} designed on your {literal(src)}, checked with {literal(verdict.matrix.source)}"
                       for j, src in sorted(req.sources.items()))
    fixes = "".join(f" · {literal(fix)}" for fix in schedule_fixes(verdict))
    return f"{head} · {mode} · {'; '.join(who)}{uploaded}{fixes}"


def no_matrix_html(reason: str) -> str:
    """What a tab shows when no matrix data applies."""
    return f"<b>Whole arm:</b> no matrix data ({literal(reason)}); nothing coupled is shown"


def unchecked_html(exc: NoMatrixData) -> str:
    """What a tab shows instead of a verdict: not checked (:class:`NotChecked`, the reason and the
    fix), or no matrix data (:func:`no_matrix_html`)."""
    if isinstance(exc, NotChecked):
        return f"<b>Whole arm: not checked</b>: {literal(exc)}"
    return no_matrix_html(str(exc))


def configs_table_html(verdict: CoupledVerdict) -> str:
    """Per configuration: all loops together (generalized Nyquist), the least damped mode."""
    ts = verdict.check.ts_s
    rows = []
    for c in verdict.check.configs:
        st = c.stability
        state = ("stable" if st.stable else f"UNSTABLE ({st.unstable_poles} poles)" if st.unstable_poles
                 else f"unresolved at {st.max_phase_step_hz:.3g} Hz")
        if c.mode is None:
            mode = "<td>–</td><td>–</td><td>–</td>"
        else:
            r = f"{c.mode.pole_radius(ts):.5f}" if ts else "–"
            mode = f"<td>{c.mode.freq_hz:.2f}</td><td>{c.mode.decay_1_s:.2f}</td><td>{r}</td>"
        style = "" if st.stable else " style='color:#b00020'"
        rows.append(f"<tr{style}><td>{literal(c.name)}</td><td>{state}</td>{mode}</tr>")
    head = "".join(f"<th style='padding:2px 6px'>{h}</th>" for h in
                   ("configuration", "all loops together", "mode [Hz]", "decay [1/s]", "|z|"))
    return (f"<table style='border-collapse:collapse;font-size:12px'><thead><tr>{head}</tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table>")
