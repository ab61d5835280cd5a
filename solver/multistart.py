"""Multi-start search: the synthesis is local, so it descends from diverse starts in parallel and
the best feasible controller wins.

Starts: the given one (in the dashboard, the last design), the automatic lead controller, the best
lead controllers with their crossover in the low, middle and high parts of the band, the
heuristic and model-based baselines' controllers, and for a discrete design the Tustin version of
the continuous optimum; each also with the larger step cap of ``STEP_CAPS``. The first start runs
in the calling process (so the first answer comes as fast as a single descent); the others run
meanwhile in worker processes, one per core, each to convergence or the time budget. After a
given start's descent the lead starts are screened in a worker as well, so that the calling
process (the dashboard's server) is free to send that first answer; the dashboard also holds the
workers' jobs while its browser draws it (:func:`prefer_caller`). A baseline's start is
designed once, as a job of its own, and its descents (every step cap) follow. Descents are sent
to the workers as they come free, those from the lowest start first: those climb furthest and take
longest, and the last one sent would otherwise end the search alone. Every subproblem is solved
afresh, so a descent does not depend on which process ran it, when, or what it solved before, and
the winner is chosen from the results alone: the result is reproducible. The workers end with the
process that started them, however it ends (:func:`~fjrtune.solver.cancel.end_with_parent`), and
leave the terminal's Ctrl-C to it: it cancels their descents.
"""

from __future__ import annotations

import atexit
import concurrent.futures as cf
import heapq
import itertools
import multiprocessing as mp
import multiprocessing.forkserver
import multiprocessing.resource_tracker
import os
import signal
import threading
import time
import weakref
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Callable


from ._between import BETWEEN_LOG_SPACING
from .cancel import Cancelled, CancelToken, end_with_parent, raise_if_cancelled
from .controller import Controller, Structure
from .frf import FRFData
from .initial import InitialError, assess, back_off_gain, find_starts
from ._loop_data import LoopData, kept_loops
from .specs import Spec
from .result import StartOutcome, Status, SynthesisResult
from .synthesis import synthesize
from ._threads import single_blas_thread

# Default wall-time budget of a search (s); most finish far sooner.
DEFAULT_BUDGET_S = 5.0
# Each start also descends with these larger step caps: longer first steps reach other basins.
# Without the cap-2 descents, or with cap 2 alone, the ratio benchmark lost zeta on some families;
# a cap-1 descent as well changed no result and made the search half as long again.
DEFAULT_STEP_CAP = 0.5
STEP_CAPS = (2.0,)
_SLOTS = 64  # concurrent searches sharing the worker processes


@dataclass(frozen=True)
class Recipe:
    """How to make one start: a controller, or the name of a baseline computed in the worker,
    and the step cap of its descent (the largest relative rise of zeta one iteration may ask)."""

    name: str
    controller: Controller | None = None
    step_cap: float = DEFAULT_STEP_CAP

    @property
    def label(self) -> str:
        """The start's name, with its step cap when it is not the default one."""
        return self.name if self.step_cap == DEFAULT_STEP_CAP else f"{self.name}, steps {self.step_cap:g}"


# ---- shared state between the caller and the worker processes -----------------------------------
# Per search a slot of two doubles; the second is its cancel flag (the first is unused).
_shared = None
_pool: cf.ProcessPoolExecutor | None = None
_pool_lock = threading.Lock()
_free_slots = list(range(_SLOTS))
# The terminal sends Ctrl-C and its hang-up to the whole process group: the caller stops its
# searches (the cancel flags) and the pool on them, and a worker's KeyboardInterrupt would only
# print a traceback and come back as a job's result. The workers ignore them.
_GROUP_SIGNALS = {signal.SIGINT, signal.SIGHUP}


# The workers' niceness (an os.nice increment), for the pool started next (prefer_caller)
_worker_nice = 0
_pool_nice = 0  # the running pool's
# How long a search given a start waits after that start's descent before it sends the other
# starts' jobs, when the workers take every core (prefer_caller)
_hold_s = 0.0
# The dashboard's hold: about what the browser takes to draw an answer on a 2-core machine
# (bench_app, the hold on: the frame sent -> the Bode plot painted, 0.065-0.07 s median)
ANSWER_HOLD_S = 0.08


def prefer_caller(nice: int = 10, hold_s: float = ANSWER_HOLD_S) -> None:
    """Put the calling process's first answer before the rest of the search: the worker processes
    at a lower priority (niceness ``nice``; 0: the caller's), and, in a search given a start
    (``initial``), the other starts' jobs held for ``hold_s`` after that start's descent when the
    workers would take every core.

    For a caller whose own descent is an answer on screen, which the workers must not slow: the
    dashboard, whose first answer after a slider step is the descent from the last design in its
    server. A search whose caller only waits for it (the command line, the Python API) leaves the
    workers at the caller's priority: niced, they got so little of a busy machine's CPU that the
    time budget cut their descents (``bench_synthesis`` beside two CPU-bound programs: 5.3 s and
    a lower zeta, against 1.5 s). A pool running at another niceness is replaced at the next
    search that starts while no other search runs.

    The hold is for the browser, which draws that answer meanwhile. Under Linux's autogroups (the
    scheduler's default on desktop kernels) a niceness counts only against the processes of the
    same session, and the browser runs in another: the workers took as much of two cores from it
    as any program would, and plotly drew the Bode plot in 0.055-0.08 s instead of the 0.02-0.03 s
    it takes with the cores free. With the jobs held 0.08 s, bench_app's first answer was on screen
    about 0.02 s sooner (0.03-0.05 s at the 90th percentile) and the best design drawn 0.02-0.04 s
    later (docs/speed.md, app change 9). When a core is left free (more cores than workers), the
    browser draws on it and nothing is held. ``prefer_caller(0, 0.0)`` undoes both.
    """
    global _worker_nice, _hold_s
    _worker_nice = int(nice)
    _hold_s = max(0.0, float(hold_s))


def _hold(cancel: CancelToken | None) -> None:
    """Wait :data:`_hold_s` (prefer_caller) when the workers take every core, cancellable."""
    if _hold_s <= 0.0 or _workers() < (os.cpu_count() or 1):
        return
    end = time.monotonic() + _hold_s
    while (left := end - time.monotonic()) > 0:
        raise_if_cancelled(cancel)
        time.sleep(min(0.01, left))
    raise_if_cancelled(cancel)


def _init_worker(shared, nice: int = 0) -> None:
    global _shared
    end_with_parent()  # a worker left behind by a killed server would wait for work forever
    for signum in _GROUP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _GROUP_SIGNALS)  # blocked in a forkserver's workers until now
    _shared = shared
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # one process per core; BLAS threads would only compete
    from . import _ipm, _working_set

    _ipm.warm()  # inherited when forked from a warm parent; else loaded from numba's cache now, not in a first job
    _working_set.warm()
    if nice:
        try:
            os.nice(nice)  # prefer_caller
        except OSError:
            pass


def _workers() -> int:
    # one per core (at most 4): the caller only waits while they run
    return max(1, min(4, os.cpu_count() or 1))


def _get_pool():
    """The worker pool, started on first use (fork when this process runs one thread, forkserver
    otherwise, e.g. in the dashboard's server); None when processes cannot be started here."""
    global _pool, _shared, _pool_nice
    with _pool_lock:
        if _pool is not None and _pool_nice != _worker_nice and len(_free_slots) == _SLOTS:
            # another priority asked for (prefer_caller), and no search uses the workers now
            for slot in range(_SLOTS):
                _shared[2 * slot + 1] = 1.0
            _pool.shutdown(wait=True, cancel_futures=True)
            _pool = None
        if _pool is None:
            try:
                method = "fork" if threading.active_count() == 1 else "forkserver"
                ctx = mp.get_context(method)
                if method == "forkserver":
                    # imported once, in the forkserver: each worker would import the baselines'
                    # scipy.optimize (slow to import) on its first baseline design
                    ctx.set_forkserver_preload(["fjrtune.solver.multistart", "fjrtune.solver._baselines", "fjrtune.solver._ipm", "fjrtune.solver._working_set"])
                    # Started with the group's signals blocked, which its workers inherit: a Ctrl-C
                    # while a worker starts waits until its initializer ignores it (else the
                    # worker, with Python's default handler until then, prints a traceback). The
                    # resource tracker first: starting it unblocks SIGINT in this thread.
                    mp.resource_tracker.ensure_running()
                    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, _GROUP_SIGNALS)
                    try:
                        mp.forkserver.ensure_running()
                    finally:
                        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
                _shared = ctx.RawArray("d", 2 * _SLOTS)
                _pool = cf.ProcessPoolExecutor(_workers(), mp_context=ctx, initializer=_init_worker, initargs=(_shared, _worker_nice))
                _pool_nice = _worker_nice
                atexit.register(_shutdown)  # before the interpreter tears the executor's modules down
            except (OSError, ValueError, ImportError):
                _pool = None
        return _pool


def _shutdown() -> None:
    """Stop every search's descents at their next iteration and the workers (at exit)."""
    global _pool
    with _pool_lock:
        if _pool is not None:
            for slot in range(_SLOTS):
                _shared[2 * slot + 1] = 1.0
            _pool.shutdown(wait=True, cancel_futures=True)
            _pool = None


def _cancelled(slot: int) -> bool:
    return _shared is not None and slot >= 0 and _shared[2 * slot + 1] != 0.0


class _Cancelled:
    """keep_going for one descent in a worker: stop when the search was cancelled.

    Starts are not stopped for being behind: a projection of a descent's climb cannot tell a start
    that has stalled from one that stalls before it climbs again, and the random plant families of
    the property tests have both (a start at 30 % of the best zeta after six slowing iterations
    that ends 2 % above it). Every start runs to convergence or the time budget.

    Nor are descents skipped or stopped as duplicates: with every start and step cap run to the
    end on the benchmark's, the property tests' and the ratio benchmark's families, no two starts'
    controllers coincided; a step-cap variant ends elsewhere even when its default descent never
    rose at the cap (the subproblem's optimum is not unique, and the cap moves the solver's choice
    on the optimal face), or when it passes next to another descent's iterate; every subset of the
    step caps lost on some family; and running the variants only when the default-cap descents
    disagree would need a tolerance below their spread on one family but above it on another.
    """

    def __init__(self, slot: int) -> None:
        self.slot = slot

    def __call__(self, iteration: int, zeta: float) -> bool:
        return not _cancelled(self.slot)


def _start_controller(recipe: Recipe, frf: FRFData, spec: Spec, structure: Structure, loop: LoopData, max_pole_rad_s: float | None,
                      plant_unstable_poles: int, deadline: float | None = None, keep_going: Callable | None = None) -> Controller:
    """The controller a baseline's recipe starts from (``keep_going`` as for the Tustin start's
    continuous design: the search's cancel)."""
    from . import _baselines as baselines

    if recipe.name == "heuristic":
        c = baselines.heuristic(frf, spec, structure).controller
    elif recipe.name == "model":
        c = baselines.model_based(frf, spec, structure).controller
    elif recipe.name == "tustin":  # the continuous optimum, discretized, its gain backed off
        cont = replace(structure, qn=structure.qd, ts_s=None)
        r = synthesize(frf, spec, cont, max_pole_rad_s=max_pole_rad_s, deadline=deadline, keep_going=keep_going)
        if not r.feasible:
            raise InitialError(f"tustin start: the continuous design failed ({r.diagnosis})")
        c = r.controller.discretize(structure.ts_s)
        backed = back_off_gain(loop, spec, c, plant_unstable_poles)
        c = c if backed is None else backed[0]
    else:
        raise ValueError(f"unknown start {recipe.name!r}")
    if c is None:
        raise InitialError(f"the {recipe.name} baseline found no controller")
    return c


_packings = itertools.count()
# Each data object's packing token (id -> (weak reference, token)): the same object keeps its token
# from search to search, so that a worker unpacks it and builds its points once, not once per search
_tokens: dict[int, tuple[weakref.ref, str]] = {}


def _token(frf: FRFData) -> str:
    """The packing token of ``frf``: the same for the same object, new for any other (an id of
    an object gone is not reused for another)."""
    with _cache_lock:
        hit = _tokens.get(id(frf))
        if hit is not None and hit[0]() is frf:
            return hit[1]
        for key in [k for k, (ref, _) in _tokens.items() if ref() is None]:
            del _tokens[key]
        token = f"{os.getpid()}:{next(_packings)}"
        _tokens[id(frf)] = (weakref.ref(frf), token)
        return token


def _pack(frf: FRFData) -> tuple:
    """FRF data as plain picklable parts (its metadata is a read-only mapping proxy), with a token
    that names the data object (:func:`_token`): a worker unpacks it, and builds its descents'
    points, once."""
    return (_token(frf), [c.freq_hz for c in frf.configs], [c.response for c in frf.configs], list(frf.names),
            [c.theta for c in frf.configs], dict(frf.metadata), frf.source)


def _unpack(packed: tuple) -> FRFData:
    """The FRF data :func:`_pack` took apart."""
    return FRFData.from_arrays(*packed[1:3], names=packed[3], thetas=packed[4], metadata=packed[5], source=packed[6])


_cache_lock = threading.Lock()  # the packing tokens'


def _loops(frf: FRFData, structure: Structure, kwargs: dict) -> tuple[LoopData, LoopData]:
    """A descent's points (lines and between them) and the lines alone, for a search's keyword
    arguments (:func:`fjrtune.solver._loop_data.kept_loops`)."""
    return kept_loops(frf, structure, kwargs.get("between", BETWEEN_LOG_SPACING))


# In a worker: the last searches' data, unpacked once, and their descents' points per structure
# (every job of a search sends the same packing; a job then only descends)
_unpacked: dict[str, FRFData] = {}
_UNPACKED_KEPT = 4


def _worker_data(packed: tuple, structure: Structure, kwargs: dict) -> tuple[FRFData, tuple[LoopData, LoopData]]:
    """The FRF data of a packing and its descents' points (:func:`_loops`), made once per worker."""
    frf = _unpacked.get(packed[0])
    if frf is None:
        while len(_unpacked) >= _UNPACKED_KEPT:
            _unpacked.pop(next(iter(_unpacked)))
        frf = _unpacked[packed[0]] = _unpack(packed)
    return frf, _loops(frf, structure, kwargs)


def _failed(recipe: Recipe, structure: Structure, message: str, seconds: float) -> SynthesisResult:
    """The record of a start that could not be made."""
    return SynthesisResult(None, 0.0, False, Status.INFEASIBLE, message, [], [], seconds, None, structure,
                           starts=[StartOutcome(recipe.name, None, 0.0, Status.INFEASIBLE, seconds, message)])


def _design(recipe: Recipe, frf: FRFData | tuple, spec: Spec, structure: Structure, kwargs: dict, slot: int,
            deadline: float, lines: LoopData | None = None) -> tuple[Controller | None, str, float]:
    """A baseline's start, designed once for all its step caps (in a worker process, ``frf``
    packed by :func:`_pack`, or in the caller, which may pass the lines' ``LoopData``): (controller
    or None, why not, seconds)."""
    t0 = time.perf_counter()
    if isinstance(frf, tuple):
        frf, (_, lines) = _worker_data(frf, structure, kwargs)
    if _cancelled(slot):
        raise Cancelled("cancelled")
    try:
        if time.monotonic() > deadline:
            raise InitialError(f"{recipe.label}: not started, the time budget was spent")
        # the lines alone (as _loops' second, without the points between)
        loop = LoopData.build(frf, structure) if lines is None else lines
        c = _start_controller(recipe, frf, spec, structure, loop, kwargs.get("max_pole_rad_s"), kwargs.get("plant_unstable_poles", 0),
                              deadline, _Cancelled(slot))
        return c, "", time.perf_counter() - t0
    except (InitialError, ValueError) as exc:
        return None, str(exc), time.perf_counter() - t0


def _run(recipe: Recipe, frf: FRFData | tuple, spec: Spec, structure: Structure, kwargs: dict, slot: int, deadline: float,
         loops: tuple[LoopData, LoopData] | None = None, after_iteration: Callable[[], None] | None = None) -> SynthesisResult:
    """One descent from the recipe's controller (in a worker process, ``frf`` packed by
    :func:`_pack`, or in the caller, which may pass :func:`_loops`' pair, and a function to call
    after each of its iterations)."""
    t0 = time.perf_counter()
    if isinstance(frf, tuple):
        frf, loops = _worker_data(frf, structure, kwargs)
    full, loop = _loops(frf, structure, kwargs) if loops is None else loops
    try:
        if time.monotonic() > deadline:
            raise InitialError(f"{recipe.label}: not started, the time budget was spent")
        start = assess(loop, spec, recipe.controller, recipe.name, kwargs.get("plant_unstable_poles", 0))
    except (InitialError, ValueError) as exc:
        return _failed(recipe, structure, str(exc), time.perf_counter() - t0)
    if _cancelled(slot):
        raise Cancelled("cancelled")
    keep_going = _Cancelled(slot)
    if after_iteration is not None:
        def keep_going(iteration: int, zeta: float, cancelled=keep_going) -> bool:
            after_iteration()
            return cancelled(iteration, zeta)
    return synthesize(frf, spec, structure, start, loop=full, deadline=deadline, keep_going=keep_going, step_cap=recipe.step_cap, **kwargs)


def _baseline_recipes(structure: Structure, baselines: bool) -> list[Recipe]:
    """The starts designed in the workers (no controller until then), in their order."""
    out = [Recipe("tustin")] if structure.ts_s is not None else []
    return out + ([Recipe("heuristic"), Recipe("model")] if baselines else [])


def _lead_recipes(loop: LoopData, spec: Spec, initial: Controller | None, plant_unstable_poles: int,
                  max_pole_rad_s: float | None) -> tuple[list[Recipe], str]:
    """The given start and the lead controllers of :func:`find_starts`, and why the automatic
    search found no start meeting the spec (empty when it did)."""
    out = [Recipe("last design", initial)] if initial is not None else []
    note = ""
    try:
        found = find_starts(loop, spec, plant_unstable_poles, max_pole_rad_s)
        out += [Recipe(s.name, s.controller) for s in found]
        note = found[0].note
    except InitialError as exc:
        note = str(exc)
    return out, note


def _lead_job(packed: tuple, spec: Spec, structure: Structure, initial: Controller | None, plant_unstable_poles: int,
              max_pole_rad_s: float | None) -> tuple[list[Recipe], str]:
    """:func:`_lead_recipes` in a worker process, on FRF data packed by :func:`_pack`."""
    return _lead_recipes(_worker_data(packed, structure, {})[1][1], spec, initial, plant_unstable_poles, max_pole_rad_s)


def _result(future: cf.Future, cancel: CancelToken | None):
    """The future's result, waited for with ``cancel`` looked at every 50 ms."""
    while not cf.wait([future], timeout=0.05).done:
        raise_if_cancelled(cancel)
    return future.result()


def _with_caps(starts: list[Recipe]) -> list[Recipe]:
    return starts + [replace(r, step_cap=cap) for cap in STEP_CAPS for r in starts]


def recipes(frf: FRFData, spec: Spec, structure: Structure, initial: Controller | None = None, *, loop: LoopData | None = None,
            plant_unstable_poles: int = 0, max_pole_rad_s: float | None = None, baselines: bool = True) -> tuple[list[Recipe], str]:
    """The starts of a search, in the order they are recorded (each start again with every cap
    of ``STEP_CAPS`` at the end), and why the automatic search found no start meeting the spec
    (empty when it did)."""
    loop = LoopData.build(frf, structure) if loop is None else loop
    leads, note = _lead_recipes(loop, spec, initial, plant_unstable_poles, max_pole_rad_s)
    return _with_caps(leads + _baseline_recipes(structure, baselines)), note


def _start_zeta(loop: LoopData, controller: Controller) -> float:
    """The start's zeta on the lines (0 for a controller that does not fit the structure: its
    descent fails at once)."""
    try:
        return loop.zeta(loop.coefficients(controller))
    except ValueError:
        return 0.0


def _key(recipe: Recipe) -> tuple[str, float]:
    return recipe.name, recipe.step_cap


@single_blas_thread
def search(
    frf: FRFData,
    spec: Spec,
    structure: Structure = Structure(),
    initial: Controller | None = None,
    *,
    budget_s: float = DEFAULT_BUDGET_S,
    baselines: bool = True,
    parallel: bool = True,
    cancel: CancelToken | None = None,
    on_result: Callable[[SynthesisResult], None] | None = None,
    **kwargs,
) -> SynthesisResult:
    """Descend from every start (:func:`recipes`) and return the best feasible result.

    Every recipe's descent runs to convergence (or the time budget), wherever and whenever it
    runs, so the result does not depend on the machine's load. A baseline's start (heuristic,
    model, Tustin) is designed once, as a job of its own, and then handed to its descents (one
    per step cap): the same controller each would design again.

    Parameters
    ----------
    frf, spec, structure
        As for :func:`fjrtune.solver.synthesis.synthesize`.
    initial : Controller, optional
        A start to try first (the dashboard's last design); it runs in the calling process.
    budget_s : float
        Wall-time budget of the search; descents still running then return their best so far.
    baselines : bool
        Also start from the heuristic and model-based baselines' controllers.
    parallel : bool
        Run the starts after the first in worker processes (False: one after the other here).
    cancel : CancelToken, optional
        When set, every descent stops and :class:`~fjrtune.solver.cancel.Cancelled` is raised.
    on_result : callable, optional
        ``on_result(result)`` for the first feasible result and for every better one, as they come.
    **kwargs
        Passed to every :func:`~fjrtune.solver.synthesis.synthesize` (``max_pole_rad_s``, ...).

    Returns
    -------
    SynthesisResult
        The best one, with ``starts`` listing every start's outcome (best first is not implied:
        they are in the order of :func:`recipes`) and ``seconds`` the search's wall time.
    """
    from . import _ipm, _working_set

    # compiled (or loaded from numba's cache) before the budget starts, and before the pool: a
    # first compile takes seconds, which the budget would otherwise spend on no design; forked
    # workers inherit it, the others find the cache written instead of each compiling it at once
    _ipm.warm()
    _working_set.warm()
    t0 = time.perf_counter()
    deadline = time.monotonic() + budget_s
    pup, max_pole = kwargs.get("plant_unstable_poles", 0), kwargs.get("max_pole_rad_s")
    state = _Search(frf, spec, structure, kwargs, cancel, on_result, deadline)
    if initial is not None:
        # the given start first, before the other starts are even searched for: the dashboard's
        # first answer after a slider step comes as fast as one descent from the last design
        state.descend_here(Recipe("last design", initial))
        if parallel:
            _hold(cancel)  # while the dashboard's browser draws that answer (prefer_caller)
    bases = _baseline_recipes(structure, baselines)
    leads, note = None, ""
    if not bases and not (parallel and initial is not None):
        # the lead starts are screened on the lines, after the given start's descent
        leads, note = _lead_recipes(state.lines, spec, initial, pup, max_pole)
        if not leads:
            seconds = time.perf_counter() - t0
            return SynthesisResult(None, 0.0, False, Status.INFEASIBLE, note or "no start could be built", [], [], seconds, None, structure)
    pool = _get_pool() if parallel else None
    slot = _take_slot() if pool is not None else -1
    workers = None
    try:
        if slot >= 0:
            workers = _Workers(state, pool, slot)
            plan, note = workers.run(initial, leads, note, bases, pup, max_pole)
        else:
            plan, note = state.run_here(initial, leads, note, bases, pup, max_pole)
    except BaseException:
        if slot >= 0:
            _shared[2 * slot + 1] = 1.0  # every descent of this search stops at its next iteration
        for f in workers.futures if workers is not None else ():
            f.cancel()
        raise
    finally:
        if slot >= 0:
            if workers is not None and workers.futures:
                cf.wait(list(workers.futures))  # the slot is reused only when no descent reads it any more
            with _pool_lock:
                _free_slots.append(slot)
    return state.outcome(plan, note, t0)


def _take_slot() -> int:
    """A free slot of the shared cancel flags, cleared (-1 when all are taken)."""
    with _pool_lock:
        slot = _free_slots.pop() if _free_slots else -1
    if slot >= 0:
        _shared[2 * slot + 1] = 0.0
    return slot


class _Search:
    """One search's state: every start's result and the best so far, reported as it comes."""

    def __init__(self, frf: FRFData, spec: Spec, structure: Structure, kwargs: dict, cancel: CancelToken | None,
                 on_result: Callable[[SynthesisResult], None] | None, deadline: float) -> None:
        self.frf, self.spec, self.structure, self.kwargs = frf, spec, structure, kwargs
        self.cancel, self.on_result, self.deadline = cancel, on_result, deadline
        self.here = {**kwargs, "cancel": cancel}  # a descent in this process is stopped by the token itself
        self.results: dict[tuple[str, float], SynthesisResult] = {}
        self.best: SynthesisResult | None = None

    def take(self, recipe: Recipe, r: SynthesisResult) -> None:
        """Record a descent's result; report it when it is the best so far."""
        self.results[_key(recipe)] = r
        if r.feasible and (self.best is None or r.zeta_rad_s > self.best.zeta_rad_s):
            self.best = r
            if self.on_result is not None:
                self.on_result(r)

    @cached_property
    def loops(self) -> tuple[LoopData, LoopData]:
        """The descents' points and the lines alone (:func:`_loops`), built once for the descents here."""
        return _loops(self.frf, self.structure, self.kwargs)

    @property
    def lines(self) -> LoopData:
        """The lines alone, where the lead starts and the baselines' are made: the descents' data
        without the points between the lines (equal to ``LoopData.build(frf, structure)``)."""
        return self.loops[1]

    def descend_here(self, recipe: Recipe, after_iteration: Callable[[], None] | None = None) -> None:
        """One descent in this process (``after_iteration()`` after each of its iterations)."""
        self.take(recipe, _run(recipe, self.frf, self.spec, self.structure, self.here, -1, self.deadline, self.loops, after_iteration))

    def designed(self, recipe: Recipe, out: tuple[Controller | None, str, float]) -> list[Recipe]:
        """A baseline's descents, one per step cap, from the start designed once; when it could
        not be made, each is recorded with the reason (designing it again would fail the same way)."""
        controller, message, seconds = out
        if controller is not None:
            return [Recipe(recipe.name, controller, cap) for cap in (DEFAULT_STEP_CAP, *STEP_CAPS)]
        for k, cap in enumerate((DEFAULT_STEP_CAP, *STEP_CAPS)):
            self.results[(recipe.name, cap)] = _failed(recipe, self.structure, message, seconds if k == 0 else 0.0)
        return []

    def run_here(self, initial: Controller | None, leads: list[Recipe] | None, note: str, bases: list[Recipe], pup: int,
                 max_pole: float | None) -> tuple[list[Recipe], str]:
        """Every start's descents one after the other in this process: (the plan, the lead note)."""
        if leads is None:
            leads, note = _lead_recipes(self.lines, self.spec, initial, pup, max_pole)
        plan = _with_caps(leads + bases)
        for r in leads + bases:
            raise_if_cancelled(self.cancel)
            if r.controller is None:
                todo = self.designed(r, _design(r, self.frf, self.spec, self.structure, self.kwargs, -1, self.deadline, self.lines))
            else:
                todo = [r] + [replace(r, step_cap=cap) for cap in STEP_CAPS]
            for v in todo:
                raise_if_cancelled(self.cancel)
                if _key(v) not in self.results:
                    self.descend_here(v)
        return plan, note

    def outcome(self, plan: list[Recipe], note: str, t0: float) -> SynthesisResult:
        """The best result, with every start's outcome in the plan's order."""
        results = self.results
        ran = [r for r in plan if _key(r) in results]
        outcomes = [replace(results[_key(r)].starts[0] if results[_key(r)].starts else
                            StartOutcome(r.name, None, 0.0, results[_key(r)].status, results[_key(r)].seconds), name=r.label) for r in ran]
        # the winner from the results alone, not from the order they came in: on a tie of zeta the
        # first start in the plan's order wins, so the design is the same however the starts ran
        # a design the data's low end limits (its zeta measures the data's floor) only when no other is found
        winner = max((results[_key(r)] for r in ran if results[_key(r)].feasible),
                     key=lambda r: (r.status != Status.DATA_LIMITED, r.zeta_rad_s), default=None)
        seconds = time.perf_counter() - t0
        if winner is None:
            reasons = "; ".join(dict.fromkeys(f"{o.name}: {o.note}" for o in outcomes if o.note)) or note
            diagnosis = note or reasons or "no start led to a controller meeting the spec"
            return SynthesisResult(None, 0.0, False, Status.INFEASIBLE, diagnosis, [], [], seconds, None, self.structure, starts=outcomes)
        return replace(winner, seconds=seconds, starts=outcomes)


class _Workers:
    """A search's jobs in the worker processes: the baselines' designs, and the descents sent as
    workers come free, those starting lowest first."""

    def __init__(self, search: _Search, pool: cf.ProcessPoolExecutor, slot: int) -> None:
        self.search, self.pool, self.slot = search, pool, slot
        self.packed = _pack(search.frf)
        self.lines = search.lines
        self.waiting: list[tuple[float, int, Recipe]] = []  # descents not yet sent: (start's zeta, order, recipe)
        self.order = itertools.count()  # ties in the order they came
        self.futures: dict[cf.Future, Recipe] = {}  # descents (and baseline designs) sent
        self.collected: set[cf.Future] = set()  # those whose results are taken

    def send(self, fn: Callable, recipe: Recipe) -> None:
        s = self.search
        self.futures[self.pool.submit(fn, recipe, self.packed, s.spec, s.structure, s.kwargs, self.slot, s.deadline)] = recipe

    def queue(self, descents: list[Recipe]) -> None:
        """Descents to send when a worker comes free."""
        for r in descents:
            heapq.heappush(self.waiting, (_start_zeta(self.lines, r.controller), next(self.order), r))

    def dispatch(self, limit: int) -> None:
        """Send waiting descents until ``limit`` jobs are in flight, those starting lowest
        first: they climb furthest, so the longest run while the others fill the gaps (the
        slowest descent sent last would end the search alone)."""
        while self.waiting and sum(not f.done() for f in self.futures) < limit:
            self.send(_run, heapq.heappop(self.waiting)[2])

    def run(self, initial: Controller | None, leads: list[Recipe] | None, note: str, bases: list[Recipe], pup: int,
            max_pole: float | None) -> tuple[list[Recipe], str]:
        """Every start's descents, this process taking the first lead start's: (the plan, the lead note)."""
        s = self.search
        # With a given start, its descent has given the first answer, and the lead starts are
        # screened in a worker: the screen (many small numpy steps) here held the GIL while the
        # dashboard's server sent that answer to the page.
        lead_job = (self.pool.submit(_lead_job, self.packed, s.spec, s.structure, initial, pup, max_pole)
                    if leads is None and initial is not None else None)
        # the baselines' designs first: they are the costliest part of a start, and the
        # workers make them while the lead starts are searched here
        for r in bases:
            self.send(_design, r)
        if leads is None:
            leads, note = _result(lead_job, s.cancel) if lead_job is not None else _lead_recipes(self.lines, s.spec, initial, pup, max_pole)
        plan = _with_caps(leads + bases)
        # This process descends from the first lead start (the first answer as fast as one
        # descent); the workers take the others, and a baseline's once it is designed. Jobs are
        # sent only as workers come free, so that the order is chosen when the costliest are
        # known: a baseline's descents, which start lowest, go before the lead starts' waiting
        # then. This process's own descent looks for free workers after each of its iterations.
        own = plan[0] if plan[0].controller is not None and _key(plan[0]) not in s.results else None
        self.queue([r for r in plan if r.controller is not None and r is not own and _key(r) not in s.results])
        self.take_done(0.0)  # a baseline designed meanwhile: its descents are queued too
        if own is not None:
            s.descend_here(own, after_iteration=lambda: self.take_done(0.0))
        self.collect()
        return plan, note

    def take_done(self, wait_s: float) -> bool:
        """Take the results of the jobs done (waiting up to ``wait_s`` for one when none is),
        then send the waiting descents to the workers that are free; False when no job is left."""
        self._take([f for f in self.futures if f not in self.collected and f.done()])
        self.dispatch(_workers())
        pending = [f for f in self.futures if f not in self.collected]
        if not pending:
            return False
        if wait_s > 0:
            done, _ = cf.wait(pending, timeout=wait_s, return_when=cf.FIRST_COMPLETED)
            if done:
                self._take(done)
                self.dispatch(_workers())  # to the workers just freed
        return True

    def _take(self, done) -> None:
        """Record the results of the jobs ``done``: a baseline's design queues its descents."""
        for f in done:
            self.collected.add(f)
            recipe = self.futures[f]
            try:
                out = f.result()
            except Cancelled:
                continue
            if recipe.controller is None:
                self.queue(self.search.designed(recipe, out))
            else:
                self.search.take(recipe, out)

    def collect(self) -> None:
        """Take the jobs' results as they come, sending the waiting descents meanwhile."""
        while self.take_done(0.05):
            raise_if_cancelled(self.search.cancel)
