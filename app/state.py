"""The dashboard's state, without any GUI: data sets, settings, designs per joint.

A browser tab owns one :class:`SessionState`. The GUI turns control values into
:class:`TuneSettings`, asks for a :class:`DesignRequest`, runs :func:`run_design` in the tab's
worker thread and hands the outcome back with :meth:`SessionState.accept`. Failures leave the
last good design in place.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any, Sequence

from fjrtune.solver.methods import DRIVE_TS_S, METHODS, Method
from fjrtune.solver.frf import FRFData
from fjrtune.solver.specs import Spec



@dataclass(frozen=True)
class TuneSettings:
    """Everything a design depends on besides the data: the spec and the controller structure.

    Parameters
    ----------
    gm, pm_deg, mt, alpha, n, tau_s, stiffness
        The :class:`~fjrtune.solver.specs.Spec` (slider values; ``stiffness`` is the dynamic
        stiffness K in Nm/rad, 0 for off).
    order : int
        Controller order (numerator and denominator).
    integrator : bool
        Fix an integrator in the controller.
    method : {"fjrtune", "model", "heuristic"}
        Design method of the active design.
    compare : bool
        Also design the two baselines and overlay them.
    closed : bool
        Design on the joint's effective plant (the matrix data with the other joints closed,
        :mod:`.effective`) instead of its own FRF.
    """

    gm: float = 2.0
    pm_deg: float = 30.0
    mt: float = 1.3
    alpha: float = 0.0
    n: int = 2
    tau_s: float = 0.0
    stiffness: float = 0.0
    order: int = 2
    integrator: bool = False
    method: Method = "fjrtune"
    compare: bool = False
    closed: bool = False

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r} must be one of {', '.join(METHODS)}")
        if int(self.order) != self.order or not 1 <= self.order <= 6:
            raise ValueError(f"controller order {self.order} must be an integer from 1 to 6")

    def spec(self) -> Spec:
        """The specification; ValueError (with the reason) for impossible values."""
        return Spec(gm=float(self.gm), pm_deg=float(self.pm_deg), mt=float(self.mt), alpha=float(self.alpha), n=int(self.n),
                    tau_s=float(self.tau_s), stiffness=float(self.stiffness))

    def options(self, method: Method | None = None, min_zero_hz: float | None = None) -> Any:
        """The solver's ``DesignOptions`` for ``method`` (default: the active one), with the
        controller zeros' floor ``min_zero_hz`` (default: the solver's, a decade below the data)."""
        from fjrtune.solver.design import DesignOptions

        method = method or self.method
        spec = self.spec()
        if method != "fjrtune":
            # the baselines keep their own rules: no stiffness bound (as the arm's defaults,
            # fjrtune.robot.controllers.robot_options); their tables still show what they reach
            spec = replace(spec, stiffness=0.0)
        return DesignOptions(
            spec=spec, order=int(self.order), integrator=bool(self.integrator), discrete=False,
            ts_s=DRIVE_TS_S, method=method, min_zero_hz=min_zero_hz,
        )

    def design_key(self, method: Method) -> tuple:
        """What a design with ``method`` depends on (the compare flag does not count)."""
        return (method, self.options(method).spec, int(self.order), bool(self.integrator))


@dataclass(frozen=True)
class DesignRequest:
    """One design job for the worker: a joint's data and settings, and the controller to start the
    fjrtune synthesis from (the joint's last good fjrtune design of the same structure, if any).

    ``frf`` is the joint's data set (its identity says which data the design belongs to); with
    ``settings.closed`` the worker designs on the effective FRF that ``closed``
    (:class:`~fjrtune.app.effective.ClosedLoops`) gives instead."""

    joint: int
    frf: FRFData
    settings: TuneSettings
    initial: Any = None
    closed: Any = None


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
    """

    request: DesignRequest
    design: Any
    baselines: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0
    cached: bool = False
    design_frf: FRFData | None = None
    choice: str = ""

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
        out = {self.request.settings.method: list(self.design.analysis)}
        out.update({m: list(d.analysis) for m, d in self.baselines.items()})
        return out

    @property
    def zetas(self) -> dict[str, float | None]:
        """Method -> sensitivity crossover zeta (rad/s)."""
        out = {self.request.settings.method: _zeta(self.design)}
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
        return list(getattr(synthesis, "warnings", None) or [])

    def gains(self) -> Any:
        """The active design as a gains file, ``frf.source`` naming the data's file."""
        gains = self.design.gains(source_name=self.data.source)
        frf = dict(gains.frf)
        frf.setdefault("source", self.data.source)
        frf["joint"] = self.request.joint
        return replace(gains, frf=frf)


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
        with self._lock:
            item = self._items.get((id(frf),) + key)
            if item is None or item[0] is not frf:
                return None
            self._items.move_to_end((id(frf),) + key)
            return item[1]

    def put(self, frf: FRFData, key: tuple, design: Any) -> None:
        with self._lock:
            self._items[(id(frf),) + key] = (frf, design)
            self._items.move_to_end((id(frf),) + key)
            while len(self._items) > self._size:
                self._items.popitem(last=False)


CACHE = DesignCache()


def design_one(
    frf: FRFData, settings: TuneSettings, method: Method, cache: DesignCache = CACHE, initial: Any = None,
    cancel: Any = None, on_progress: Any = None, min_zero_hz: float | None = None,
) -> Any:
    """One design (cached). Raises the solver's DesignError, or ValueError, with the reason.

    ``initial`` (fjrtune only) starts the synthesis next to the previous design: a slider step
    then takes a few iterations instead of a search from scratch. If that start fails, the design
    is made from scratch. ``cancel`` (a ``threading.Event``) withdraws the request: the solver
    raises :class:`~fjrtune.solver.cancel.Cancelled` at its next subproblem and nothing is cached.
    ``on_progress(design)`` (fjrtune only) gets the multi-start's first design (the descent from
    ``initial``, within a single descent's time) and every better one while the search goes on.
    ``min_zero_hz``: the controller zeros' floor (:meth:`TuneSettings.options`).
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
            result = design(frf, options, initial=initial, cancel=cancel, on_progress=on_progress)
        except DesignError:
            result = None
    if result is None:
        result = design(frf, options, cancel=cancel, on_progress=on_progress if method == "fjrtune" else None)
    cache.put(frf, key, result)
    return result


def run_design(request: DesignRequest, cache: DesignCache = CACHE, cancel: Any = None, progress: Any = None,
               frf: FRFData | None = None, incumbent: Any = None) -> DesignOutcome:
    """The worker's job: the active design, and the baselines when comparing.

    ``frf`` replaces ``request.frf`` as the data designed on (the joint's effective FRF); the
    outcome records it as ``design_frf``. ``incumbent`` (a Design, with ``frf``: the method's
    coupled-aware default of the joint, :func:`fjrtune.app.effective.default_design`) replaces the
    active design when, carried over to ``frf``, it reaches the higher zeta
    (:func:`fjrtune.robot.coupled_design.better_on`).

    ``progress(outcome)`` gets an outcome for each intermediate design of the multi-start (the
    first comes as fast as one descent from the last design; later ones are better), before the
    search and the baselines finish.

    Raises
    ------
    ValueError
        (including the solver's ``DesignError``) when the active design fails; the message is
        the diagnosis. A failed baseline only adds a note.
    fjrtune.solver.cancel.Cancelled
        When ``cancel`` (a ``threading.Event``) is set while it runs.
    """
    t0 = time.perf_counter()
    settings = request.settings
    data = request.frf if frf is None else frf
    # the arm's own data (and its effective plants) keep the zeros in the arm's design band, as its
    # default controllers do (fjrtune.robot.controllers.robot_options): its slowest mode sits next
    # to the lowest zero
    floor = zero_floor_hz(request.frf, settings)
    cached = cache.get(data, settings.design_key(settings.method) + (floor,)) is not None
    on_progress = None
    if progress is not None:
        def on_progress(d: Any) -> None:
            progress(DesignOutcome(request, d, {}, [], time.perf_counter() - t0, False, frf))
    main = design_one(data, settings, settings.method, cache, request.initial, cancel, on_progress, floor)
    choice = ""
    if incumbent is not None and frf is not None:
        from fjrtune.robot.coupled_design import better_on

        redesign = main
        main, kept = better_on(main, incumbent, frf)
        if kept:
            choice = (f"the coupled-aware default carried over (its redesign on the effective plant reached "
                      f"ζ = {redesign.zeta_rad_s:.4g} rad/s)")
    baselines: dict[str, Any] = {}
    notes: list[str] = []
    if settings.compare:
        for method in METHODS:
            if method == settings.method or method == "fjrtune":
                continue
            try:
                baselines[method] = design_one(data, settings, method, cache, cancel=cancel, min_zero_hz=floor)
            except ValueError as exc:
                notes.append(f"baseline '{method}': {exc}")
    return DesignOutcome(request, main, baselines, notes, time.perf_counter() - t0, cached, frf, choice)


class SessionState:
    """One tab's state: active data per joint, settings per joint, last good design per joint.

    Parameters
    ----------
    datasets : dict of joint number to FRFData
        The data the tab starts with (shared, immutable).
    joint : int, optional
        The joint shown first; default joint 3 if present (the paper's example), else the first.
    closed_joints : collection of int
        Joints that start with "other joints closed" (``TuneSettings.closed``).
    matrix_names : list of str, optional
        The configurations of the tab's matrix data: a closed joint's design data has these.
    """

    def __init__(self, datasets: dict[int, FRFData], joint: int | None = None, closed_joints: Any = (),
                 matrix_names: list[str] | None = None) -> None:
        if not datasets:
            raise ValueError("no FRF data to tune on")
        self.datasets: dict[int, FRFData] = dict(sorted(datasets.items()))
        self.matrix_names = list(matrix_names) if matrix_names else None
        closed = set(closed_joints) if self.matrix_names else set()
        self.settings: dict[int, TuneSettings] = {j: replace(default_settings(j, frf), closed=j in closed)
                                                  for j, frf in self.datasets.items()}
        self.outcomes: dict[int, DesignOutcome] = {}
        self.joint: int = joint if joint in self.datasets else (3 if 3 in self.datasets else next(iter(self.datasets)))
        self.config: str = self.names[0]
        self._lock = threading.RLock()

    @property
    def names(self) -> list[str]:
        """The active joint's configurations: the matrix data's when it designs with the other
        joints closed, else its own FRF's."""
        if self.settings[self.joint].closed and self.matrix_names:
            return list(self.matrix_names)
        return self.frf.names

    @property
    def joints(self) -> list[int]:
        return list(self.datasets)

    @property
    def frf(self) -> FRFData:
        """The active joint's data."""
        return self.datasets[self.joint]

    @property
    def outcome(self) -> DesignOutcome | None:
        """The active joint's last good design."""
        return self.outcomes.get(self.joint)

    def _keep_config(self) -> None:
        """The selected configuration, or the first when the active joint's data lack it."""
        if self.config not in self.names:
            self.config = self.names[0]

    def set_matrix_names(self, names: list[str]) -> None:
        """The tab's matrix data changed: its configurations are a closed joint's from now on."""
        with self._lock:
            self.matrix_names = list(names)
            self._keep_config()

    def select_joint(self, joint: int) -> None:
        with self._lock:
            if joint not in self.datasets:
                raise ValueError(f"no FRF data for joint {joint}; have {', '.join(map(str, self.joints))}")
            self.joint = joint
            self._keep_config()

    def select_config(self, name: str) -> None:
        with self._lock:
            if name not in self.names:
                raise KeyError(f"no configuration {name!r}; have {', '.join(self.names)}")
            self.config = name

    def update_settings(self, settings: TuneSettings) -> DesignRequest:
        """Store the active joint's settings (they must give a valid spec) and make a request."""
        settings.spec()  # ValueError with the reason, before anything is stored
        if settings.closed and not self.matrix_names:
            raise ValueError("no matrix data applies to the arm, so a joint cannot be designed with the other joints closed")
        with self._lock:
            self.settings[self.joint] = settings
            self._keep_config()
            return self.request()

    def request(self, joint: int | None = None) -> DesignRequest:
        with self._lock:
            j = self.joint if joint is None else joint
            settings = self.settings[j]
            last = self.outcomes.get(j)
            initial = None
            if last is not None and last.request.frf is self.datasets[j] and settings.method == "fjrtune":
                prev = last.request.settings
                if prev.method == "fjrtune" and (prev.order, prev.integrator) == (settings.order, settings.integrator):
                    initial = last.design.controller
            return DesignRequest(j, self.datasets[j], settings, initial)

    def replace_data(self, joint: int, frf: FRFData) -> DesignRequest:
        """Make ``frf`` the active data of ``joint`` (added if new) and select that joint.

        The joint is then designed on ``frf`` as measured ("other joints closed" off): the
        effective plant would come from the matrix data, not from the file just uploaded.
        """
        with self._lock:
            self.datasets[joint] = frf
            self.datasets = dict(sorted(self.datasets.items()))
            self.settings[joint] = replace(self.settings.get(joint, TuneSettings()), closed=False)
            self.joint = joint
            self.config = frf.names[0]
            return self.request()

    def accept(self, outcome: DesignOutcome) -> bool:
        """Keep an outcome if it still matches the joint's data and settings; True if kept."""
        with self._lock:
            req = outcome.request
            if self.datasets.get(req.joint) is not req.frf or self.settings.get(req.joint) != req.settings:
                return False
            self.outcomes[req.joint] = outcome
            return True

    def missing_joints(self) -> list[int]:
        """Joints without a design for their current data and settings."""
        with self._lock:
            return [j for j in self.datasets if not self._current(j)]

    def _current(self, joint: int) -> bool:
        o = self.outcomes.get(joint)
        return o is not None and o.request.frf is self.datasets[joint] and o.request.settings == self.settings[joint]


# The grids of the dashboard's alpha, stiffness and tau controls (alpha and the stiffness K on
# log10 scales, leftmost: off). K's first step above off is 10 ** -0.99 = 0.10 Nm/rad, its top 1e5.
ALPHA_LOG10_STEP = 0.01
ALPHA_OFF_LOG10 = -6.0
STIFFNESS_LOG10_STEP = 0.01
STIFFNESS_OFF_LOG10 = -1.0
STIFFNESS_MAX_LOG10 = 5.0
TAU_STEP_S = 0.0005


def alpha_to_control(alpha: float) -> float:
    """The alpha control's value (log10 alpha; ``ALPHA_OFF_LOG10`` for 0, the bound off)."""
    return ALPHA_OFF_LOG10 if alpha <= 0 else round(math.log10(alpha), 6)


def alpha_from_control(value: float) -> float:
    """alpha for the control's value (inverse of :func:`alpha_to_control`: exact on its grid).

    Raises
    ------
    ValueError
        For a value above the control's top (0: alpha = 1) or not a number, which only a page
        other than the dashboard's can send (10 ** 400 would overflow).
    """
    value = float(value)
    if value <= ALPHA_OFF_LOG10 + 1e-9:
        return 0.0
    if not value <= 0.0:
        raise ValueError(f"log10 alpha = {value:g} is outside the control's range {ALPHA_OFF_LOG10:g} (off) to 0 (alpha = 1)")
    return 10.0 ** round(value, 6)


def stiffness_to_control(stiffness: float) -> float:
    """The stiffness control's value: log10 K (K in Nm/rad), ``STIFFNESS_OFF_LOG10`` for 0 (the bound off).

    Raises
    ------
    ValueError
        For a K the control cannot show: negative or not a number, at or below 10 **
        ``STIFFNESS_OFF_LOG10`` (it would read as off) or above 10 ** ``STIFFNESS_MAX_LOG10``.
    """
    stiffness = float(stiffness)
    if stiffness == 0.0:
        return STIFFNESS_OFF_LOG10
    if not stiffness > 0.0:
        raise ValueError(f"stiffness K = {stiffness:g} Nm/rad must be >= 0 (0: off)")
    value = round(math.log10(stiffness), 6)
    if not STIFFNESS_OFF_LOG10 < value <= STIFFNESS_MAX_LOG10:
        raise ValueError(f"stiffness K = {stiffness:g} Nm/rad is outside the control's range "
                         f"10^{STIFFNESS_OFF_LOG10:g} (off) to 10^{STIFFNESS_MAX_LOG10:g} Nm/rad")
    return value


def stiffness_from_control(value: float) -> float:
    """K (Nm/rad) for the stiffness control's value (inverse of :func:`stiffness_to_control`:
    exact on its grid); 0 (off) at its leftmost position.

    Raises
    ------
    ValueError
        For a value below the control's off position, above its top (5: K = 1e5 Nm/rad) or not a
        number, which only a page other than the dashboard's can send.
    """
    value = float(value)
    grid = round(value, 6) if math.isfinite(value) else value  # the page's float noise off the grid
    if grid == STIFFNESS_OFF_LOG10:
        return 0.0
    if not STIFFNESS_OFF_LOG10 < grid <= STIFFNESS_MAX_LOG10:
        raise ValueError(f"log10 K = {value:g} is outside the control's range {STIFFNESS_OFF_LOG10:g} (off) "
                         f"to {STIFFNESS_MAX_LOG10:g} (K = 1e5 Nm/rad)")
    return 10.0 ** grid


def _stiffness_on_grid(stiffness: float) -> float:
    """K on the stiffness control's grid: the step at or below it, so that the controllers designed
    for K meet it too (0 stays off; a K off the control's scale goes to its end)."""
    if stiffness <= 0:
        return 0.0
    steps = math.floor(math.log10(stiffness) / STIFFNESS_LOG10_STEP + 1e-9)
    lo, hi = round(STIFFNESS_OFF_LOG10 / STIFFNESS_LOG10_STEP) + 1, round(STIFFNESS_MAX_LOG10 / STIFFNESS_LOG10_STEP)
    return stiffness_from_control(round(min(max(steps, lo), hi) * STIFFNESS_LOG10_STEP, 6))


def default_settings(joint: int, frf: FRFData) -> TuneSettings:
    """The settings a tab starts with, and Reset spec returns to, for ``joint``'s data ``frf``.

    For the bundled arm (:func:`is_bundled`) the robot's default spec
    (:func:`fjrtune.robot.controllers.robot_spec`: alpha from the drive's torque limit, the
    roll-off of T from 40 Hz, the dynamic stiffness K the drumming asks), on the controls' grids
    (alpha to 0.01 in log10, tau to 0.5 ms, K to the 0.01-in-log10 step at or below it), so that a
    tab designs for the spec the arm's default controllers meet; for other data the margins alone (alpha, K and the roll-off
    off: nothing is known of its drive).
    """
    if not is_bundled(frf):
        return TuneSettings()
    from fjrtune.robot.controllers import robot_spec

    spec = robot_spec(joint)
    return TuneSettings(gm=spec.gm, pm_deg=spec.pm_deg, mt=spec.mt, alpha=alpha_from_control(round(math.log10(spec.alpha), 2)),
                        n=spec.n, tau_s=round(spec.tau_s / TAU_STEP_S) * TAU_STEP_S, stiffness=_stiffness_on_grid(spec.stiffness))


def bundled_frf_paths() -> list[Path]:
    """The bundled per-joint FRF files ``static_data/frf/joint1.csv`` .. ``joint7.csv`` that exist."""
    root = resources.files("fjrtune.static_data").joinpath("frf")
    paths = [Path(str(root.joinpath(f"joint{j}.csv"))) for j in range(1, 8)]
    return [p for p in paths if p.is_file()]


_BUNDLED_IDS: dict[int, FRFData] = {}  # id -> the bundled FRFs load_datasets read (kept alive so ids stay theirs)


def zero_floor_hz(frf: FRFData, settings: TuneSettings) -> float | None:
    """The lowest controller zero a design of ``frf`` with ``settings`` allows: the arm's design
    band's lower end for the arm's own data (:func:`is_bundled`) and its effective plants
    (``settings.closed``), else None (the solver's default, a decade below the data)."""
    from fjrtune.robot.coupled_design import DESIGN_BAND_MIN_HZ

    return DESIGN_BAND_MIN_HZ if is_bundled(frf) or settings.closed else None


def is_bundled(frf: FRFData) -> bool:
    """True for a bundled joint FRF read by :func:`load_datasets`: the arm's own measurement, whose
    counterpart the bundled matrix data is (not data given with ``--frf`` or uploaded)."""
    return _BUNDLED_IDS.get(id(frf)) is frf


def load_datasets(frf_paths: Sequence[str | Path] = ()) -> dict[int, FRFData]:
    """FRF data per joint: the bundled 7 joints, each replaced by a given file for its joint.

    A file's joint is its ``# joint: J`` header; a file without one is taken for the joint of
    its position on the command line (first file joint 1, ...).

    Raises
    ------
    ValueError
        For a file that cannot be read or parsed (the message names file, line, problem).
    """
    from .export import upload_joint

    datasets: dict[int, FRFData] = {}
    for path in bundled_frf_paths():
        frf = FRFData.from_csv(path)
        datasets[int(path.stem.removeprefix("joint"))] = frf
        _BUNDLED_IDS[id(frf)] = frf
    if not datasets:
        # Until the robot's measured data is bundled: the solver's generated benchmark joint.
        from fjrtune.solver.plants import benchmark_family

        _, frf = benchmark_family()
        datasets[3] = FRFData(frf.configs, {**frf.metadata, "joint": "3"}, "benchmark_family (generated)")
    joints = list(range(1, 8))
    for k, path in enumerate(frf_paths, start=1):
        frf = FRFData.from_csv(path)
        datasets[upload_joint(frf, joints, fallback=k)] = frf
    return dict(sorted(datasets.items()))
