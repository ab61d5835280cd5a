"""The dashboard's design service: a :class:`DesignRequest` in, a :class:`DesignOutcome` out.

The path runs one way: the UI makes a request (:class:`~fjrtune.app.state.SessionState`), the
service decides what the design depends on besides it (the design data: the joint's own FRF or its
effective plant with the other joints closed; the arm's zero floor; the coupled-aware default a
design on the effective plant has to beat; the design cache), calls
:func:`fjrtune.solver.design.design` and returns the outcome, which the UI renders. The service
never touches the GUI: what it has to say while it runs (an early design of the multi-start, a
wait for the defaults) goes out as a value through the one ``progress`` callback.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Collection, Mapping

from fjrtune.robot.params import N_JOINTS
from fjrtune.solver.cancel import raise_if_cancelled
from fjrtune.solver.frf import FRFData
from fjrtune.solver.methods import METHODS, Method

from .coupled import defaults_ready
from .effective import ClosedLoops, closing_notes, default_design, effective_request_frf
from .datasets import is_bundled
from .settings import TuneSettings


@dataclass(frozen=True)
class DesignRequest:
    """One design job: a joint's data and settings, and the controller to start the fjrtune
    synthesis from (the joint's last good fjrtune design of the same structure, if any).

    ``frf`` is the joint's data set (its identity says which data the design belongs to); with
    ``settings.closed`` the service designs on the effective FRF that ``closed``
    (:class:`~fjrtune.app.ClosedLoops`) gives instead."""

    joint: int
    frf: FRFData
    settings: TuneSettings
    initial: Any = None
    closed: Any = None


@dataclass(frozen=True)
class Waiting:
    """Progress: the design waits (cancellable) for ``method``'s coupled-aware defaults, which
    close the joints the tab has not designed (the first time per server only)."""

    method: str


@dataclass(frozen=True)
class DesignOutcome:
    """A finished design and, with compare on, the baselines.

    Attributes
    ----------
    request : DesignRequest
    design : solver Design
        The active method's design.
    baselines : dict of method to Design
        The other methods (compare overlay); empty without compare.
    notes : list of str
        Why a baseline is missing, in words.
    seconds : float
        Wall time of the request.
    cached : bool
        The active design came from the design cache (``design.seconds`` is its original time).
    design_frf : FRFData or None
        The data designed on when it is not ``request.frf`` (the joint's effective FRF).
    choice : str
        When the active design is the method's coupled-aware default carried over to the
        effective plant rather than the redesign there, why (the status line says it); else "".
    final : bool
        False for an intermediate design of the multi-start (the search goes on: the page marks
        it as the best so far).
    redesign_zeta_rad_s : float or None
        With ``choice``: the zeta the redesign on the effective plant reached (the status's details).
    scheduled : ScheduledDesign or None
        With the schedule on (``settings.schedule``): the scheduled design, whose ``fixed`` is
        ``design``. Its curves are each configuration's with its own frozen controller when a
        schedule was found (``scheduled.result.controller``), else the fixed design's.
    closed_notes : list of str
        Designed with the other joints closed: how a scheduled other joint could not be closed
        with its schedule (matrix data without theta: its fixed design was), one line each; shown
        among the warnings.
    """

    request: DesignRequest
    design: Any
    baselines: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0
    cached: bool = False
    design_frf: FRFData | None = None
    choice: str = ""
    final: bool = True
    redesign_zeta_rad_s: float | None = None
    scheduled: Any = None
    closed_notes: list[str] = field(default_factory=list)

    @property
    def preview(self) -> bool:
        """True for a search's design drawn before its drive's controller is made
        (:class:`fjrtune.solver.design.DesignPreview`): drawn, never kept as the tab's design."""
        return bool(getattr(self.design, "drive_pending", False))

    @property
    def schedule(self) -> Any:
        """The schedule found (a ``ScheduledController``), or None (off, or none found)."""
        return None if self.scheduled is None else self.scheduled.result.controller

    @property
    def data(self) -> FRFData:
        """The FRF the design was made on (and its plots and margins are about)."""
        return self.design_frf if self.design_frf is not None else self.request.frf

    def timing(self) -> str:
        """How long the active design took, in words (a cached one says so)."""
        if self.cached:
            return f"from the cache (designed in {self.design.seconds:.2f} s)"
        return f"designed in {self.seconds:.2f} s"

    @property
    def curves(self) -> dict[str, list]:
        """Method -> per-configuration analyses, active design first."""
        active = self.scheduled.result.analysis if self.schedule is not None else self.design.analysis
        out = {self.request.settings.method: list(active)}
        out.update({m: list(d.analysis) for m, d in self.baselines.items()})
        return out

    @property
    def zetas(self) -> dict[str, float | None]:
        """Method -> sensitivity crossover zeta (rad/s)."""
        # a schedule's zeta is its worst configuration's, as the fixed design's (the table has each one)
        z = min(self.scheduled.result.zetas) if self.schedule is not None else _zeta(self.design)
        out = {self.request.settings.method: None if z is None else float(z)}
        out.update({m: _zeta(d) for m, d in self.baselines.items()})
        return out

    @property
    def history(self) -> list:
        """The zeta history of the active design's iterations (empty for a baseline)."""
        synthesis = getattr(self.design, "synthesis", None)
        return list(getattr(synthesis, "history", None) or [])

    @property
    def warnings(self) -> list[str]:
        """What the synthesis said about the active design's result (iterates the Nyquist test
        rejected, a missed spec, subproblems only the last-resort solver solved); empty for a
        baseline."""
        synthesis = getattr(self.design, "synthesis", None)
        out = list(getattr(synthesis, "warnings", None) or [])
        out.extend(self.closed_notes)
        if self.scheduled is not None:
            r = self.scheduled.result
            if r.controller is None:
                out.append(f"no {self.request.settings.schedule} schedule: {r.diagnosis}; the fixed design is shown")
            out.extend(r.warnings)
            out.extend(f"the drive's schedule: {v}" for v in self.scheduled.discrete_violations)
        return out

    def gains(self) -> Any:
        """The active design as a gains file, ``frf.source`` naming the data's file."""
        source = self.scheduled if self.scheduled is not None else self.design
        gains = source.gains(source_name=self.data.source)
        frf = dict(gains.frf)
        frf.setdefault("source", self.data.source)
        frf["joint"] = self.request.joint
        return replace(gains, frf=frf)


Progress = Callable[["DesignOutcome | Waiting"], None]


def _zeta(design: Any) -> float | None:
    z = getattr(design, "zeta_rad_s", None)
    return float(z) if z is not None else None


class DesignCache:
    """Finished designs by (data, settings), shared by all tabs; thread-safe, least recently used out.

    Moving a slider back to a value tried before, or toggling the compare overlay, then costs
    nothing. Data sets are keyed by identity (they are immutable); the cache keeps them alive.
    """

    def __init__(self, size: int = 256) -> None:
        self._size = size
        self._items: OrderedDict[tuple, tuple[FRFData, Any]] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, frf: FRFData, key: tuple) -> Any | None:
        """The design cached for ``frf`` (this very object) and ``key``, or None."""
        with self._lock:
            item = self._items.get((id(frf),) + key)
            if item is None or item[0] is not frf:
                return None
            self._items.move_to_end((id(frf),) + key)
            return item[1]

    def put(self, frf: FRFData, key: tuple, design: Any) -> None:
        """Keep ``design`` for ``frf`` and ``key`` (the oldest entry goes when full)."""
        with self._lock:
            self._items[(id(frf),) + key] = (frf, design)
            self._items.move_to_end((id(frf),) + key)
            while len(self._items) > self._size:
                self._items.popitem(last=False)


CACHE = DesignCache()


def zero_floor_hz(frf: FRFData, settings: TuneSettings) -> float | None:
    """The lowest controller zero a design of ``frf`` with ``settings`` allows: the arm's design
    band's lower end for the arm's own data (:func:`~fjrtune.app.datasets.is_bundled`) and its
    effective plants (``settings.closed``), else None (the solver's default, a decade below the data)."""
    from fjrtune.robot.coupled_design import DESIGN_BAND_MIN_HZ

    return DESIGN_BAND_MIN_HZ if is_bundled(frf) or settings.closed else None


def design_one(
    frf: FRFData, settings: TuneSettings, method: Method, cache: DesignCache = CACHE, initial: Any = None,
    cancel: Any = None, on_progress: Any = None, min_zero_hz: float | None = None, on_preview: Any = None,
) -> Any:
    """One design (cached). Raises the solver's DesignError, or ValueError, with the reason.

    ``initial`` (fjrtune only) starts the synthesis next to the previous design: a slider step
    then takes a few iterations instead of a search from scratch. If that start fails, the design
    is made from scratch. ``cancel`` (a ``threading.Event``) withdraws the request: the solver
    raises :class:`~fjrtune.solver.cancel.Cancelled` at its next subproblem and nothing is cached.
    ``on_progress(design)`` (fjrtune only) gets the multi-start's first design (the descent from
    ``initial``, within a single descent's time) and every better one while the search goes on,
    each after ``on_preview(preview)`` of it (before its drive's controller is made:
    :class:`fjrtune.solver.design.DesignPreview`). ``min_zero_hz``: the controller zeros' floor
    (:meth:`TuneSettings.options`).
    """
    from fjrtune.solver.design import DesignError, design

    key = settings.design_key(method) + (min_zero_hz,)
    options = settings.options(method, min_zero_hz)
    found = cache.get(frf, key)
    if found is not None:
        return found
    result = None
    if initial is not None and method == "fjrtune":
        try:
            result = design(frf, options, initial=initial, cancel=cancel, on_progress=on_progress, on_preview=on_preview)
        except DesignError:
            result = None
    if result is None:
        fjrtune = method == "fjrtune"
        result = design(frf, options, cancel=cancel, on_progress=on_progress if fjrtune else None,
                        on_preview=on_preview if fjrtune else None)
    cache.put(frf, key, result)
    return result


def with_closed(request: DesignRequest, matrix: Any, outcomes: Mapping[int, DesignOutcome],
                datasets: Mapping[int, FRFData], foreign: Collection[int] = ()) -> DesignRequest:
    """``request`` with the loops that close the other joints, when it designs with them closed:
    the tab's current designs of the other joints (``outcomes`` for the data in ``datasets``) on
    the tab's ``matrix`` (None: the bundled one), and the active method, whose defaults close the
    rest (the set the whole-arm check uses).

    A joint running a schedule (one was found: ``outcome.schedule``) is closed with its drive's
    schedule (``outcome.scheduled.discrete``), frozen at each matrix configuration's theta, beside
    its fixed design (closed instead on matrix data without theta,
    :func:`fjrtune.app.effective.closing_notes`): the plant the request's joint will run against.

    The joints in ``foreign`` (designed on data that is not the matrix's arm: a user's own joint
    data with the bundled matrix) are closed by the method's defaults too: their controllers were
    tuned for another robot, and closed into this arm's matrix they would stand for nothing.
    """
    if not request.settings.closed:
        return request
    current = {j: o for j, o in outcomes.items()
               if j != request.joint and j in range(1, N_JOINTS + 1) and datasets.get(j) is o.request.frf
               and j not in foreign}
    designs = {j: o.design.discrete for j, o in current.items()}
    schedules = {j: o.scheduled.discrete for j, o in current.items() if getattr(o, "schedule", None) is not None}
    return replace(request, closed=ClosedLoops(matrix, request.settings.method, designs, schedules))


def design_data(request: DesignRequest, cancel: Any = None, progress: Progress | None = None) -> FRFData | None:
    """The FRF ``request`` is designed on: its joint's effective FRF when it designs with the
    other joints closed (waiting, cancellable, for the method's defaults the first time, which
    ``progress`` hears of as :class:`Waiting`), else None (its own data)."""
    if request.closed is None or not request.settings.closed:
        return None
    loops = request.closed
    needs_defaults = any(j not in loops.designs for j in range(1, N_JOINTS + 1) if j != request.joint)
    if needs_defaults and not defaults_ready(loops.method) and progress is not None:
        progress(Waiting(loops.method))
    frf = effective_request_frf(request.joint, loops, cancel)
    raise_if_cancelled(cancel)
    return frf


def run_design(request: DesignRequest, cache: DesignCache = CACHE, cancel: Any = None, progress: Progress | None = None,
               frf: FRFData | None = None, incumbent: Any = None) -> DesignOutcome:
    """The service's entry: the active design, and the baselines when comparing.

    The design data is :func:`design_data`'s (the joint's effective FRF when the request designs
    with the other joints closed; the outcome records it as ``design_frf``), where a design has to
    beat the method's coupled-aware default carried over to it
    (:func:`fjrtune.app.effective.default_design`,
    :func:`fjrtune.solver.multiloop.better_on`). ``frf`` and ``incumbent`` given replace both.

    ``progress(value)`` gets an outcome for each intermediate design of the multi-start (the
    first comes as fast as one descent from the last design; later ones are better), before the
    search and the baselines finish, each first as a preview (its ``preview`` True: no drive's
    controller yet, to be drawn and not kept), and :class:`Waiting` while it waits for the defaults.

    Raises
    ------
    ValueError
        (including the solver's ``DesignError``) when the active design fails; the message is
        the diagnosis. A failed baseline only adds a note.
    fjrtune.solver.cancel.Cancelled
        When ``cancel`` (a ``threading.Event``) is set while it runs.
    """
    settings = request.settings
    if frf is None:
        frf = design_data(request, cancel, progress)
        if frf is not None:
            incumbent = default_design(request.joint, settings, cancel)
    # a scheduled other joint closed with its fixed design (matrix data without theta): said in the status
    closed = (closing_notes(request.joint, request.closed)
              if frf is not None and request.closed is not None and settings.closed else [])
    t0 = time.perf_counter()  # the design's time, not the wait for its data
    data = request.frf if frf is None else frf
    # the arm's own data (and its effective plants) keep the zeros in the arm's design band, as its
    # default controllers do (fjrtune.robot.controllers.robot_options): its slowest mode sits next
    # to the lowest zero
    floor = zero_floor_hz(request.frf, settings)
    cached = cache.get(data, settings.design_key(settings.method) + (floor,)) is not None
    on_progress = on_preview = None
    if progress is not None:
        def on_progress(d: Any) -> None:
            progress(DesignOutcome(request, d, {}, [], time.perf_counter() - t0, False, frf, final=False, closed_notes=closed))

        on_preview = on_progress  # the same outcome around a DesignPreview (its ``preview`` True)
    if settings.schedule != "off":
        return _run_scheduled(request, cache, cancel, floor, t0)
    main = design_one(data, settings, settings.method, cache, request.initial, cancel, on_progress, floor, on_preview)
    redesign_zeta = _zeta(main)
    main, choice = against_default(main, incumbent, frf)
    baselines, notes = _baselines(data, settings, cache, cancel, floor) if settings.compare else ({}, [])
    return DesignOutcome(request, main, baselines, notes, time.perf_counter() - t0, cached, frf, choice,
                         redesign_zeta_rad_s=redesign_zeta if choice else None, closed_notes=closed)


def against_default(main: Any, incumbent: Any, frf: FRFData | None) -> tuple[Any, str]:
    """The redesign ``main`` on the effective plant ``frf`` or the coupled-aware default
    ``incumbent`` carried over to it, whichever reaches the higher zeta with the drive's
    controller meeting the spec, and why the default was kept (empty when it was not; the
    redesign's zeta is the outcome's ``redesign_zeta_rad_s``, not repeated here)."""
    if incumbent is None or frf is None:
        return main, ""
    from fjrtune.solver.multiloop import better_on

    chosen, kept = better_on(main, incumbent, frf)
    if not kept:
        return chosen, ""
    return chosen, "the coupled-aware default carried over (it beats the redesign on this plant)"


def _baselines(data: FRFData, settings: TuneSettings, cache: DesignCache, cancel: Any,
               floor: float | None) -> tuple[dict[str, Any], list[str]]:
    """The compare overlay: the baselines other than the active method, and why one is missing."""
    baselines: dict[str, Any] = {}
    notes: list[str] = []
    for method in METHODS:
        if method == settings.method or method == "fjrtune":
            continue
        try:
            baselines[method] = design_one(data, settings, method, cache, cancel=cancel, min_zero_hz=floor)
        except ValueError as exc:
            notes.append(f"baseline '{method}': {exc}")
    return baselines, notes


def _run_scheduled(request: DesignRequest, cache: DesignCache, cancel: Any, floor: float | None, t0: float) -> DesignOutcome:
    """A scheduled design of the request's own FRF (cached as the fixed ones): the fixed
    multi-start, then the schedule; compare adds the baselines' fixed designs as usual.

    The multi-start's early designs are not shown: the schedule starts from its final design, and
    an early fixed design drawn under a "scheduled" control would be another controller.
    """
    settings = request.settings
    cached = cache.get(request.frf, _scheduled_key(settings, floor)) is not None
    found = scheduled_one(request.frf, settings, cache, cancel, floor)
    baselines, notes = _baselines(request.frf, settings, cache, cancel, floor) if settings.compare else ({}, [])
    return DesignOutcome(request, found.fixed, baselines, notes, time.perf_counter() - t0, cached, None, scheduled=found)


def _scheduled_key(settings: TuneSettings, floor: float | None) -> tuple:
    return settings.design_key(settings.method) + (floor, "scheduled", settings.schedule_degree)


def scheduled_one(frf: FRFData, settings: TuneSettings, cache: DesignCache = CACHE, cancel: Any = None,
                  min_zero_hz: float | None = None) -> Any:
    """The scheduled design of ``frf`` with ``settings`` (``settings.schedule`` on; cached, as
    :func:`design_one`): :func:`fjrtune.solver.scheduled_design.design_scheduled`. Its
    ``discrete`` is the drive's schedule, None when no schedule was found.

    Raises the solver's DesignError, or ValueError, with the reason.
    """
    from fjrtune.solver.scheduled_design import design_scheduled

    key = _scheduled_key(settings, min_zero_hz)
    found = cache.get(frf, key)
    if found is None:
        found = design_scheduled(frf, settings.options(settings.method, min_zero_hz), settings.schedule_degree, cancel=cancel)
        cache.put(frf, key, found)
    return found
