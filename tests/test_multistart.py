"""Multi-start search: every start recorded, the best feasible one wins, the same result however
the starts are scheduled (each start's zeta that of its descent run alone, a baseline designed once
for all its step caps, ties won by plan order), cancellable, and the first answer reported before
the others finish."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from fjrtune.solver import _baselines as baselines, _loop_data, multistart
from fjrtune.solver.cancel import Cancelled
from fjrtune.solver.controller import Structure
from fjrtune.solver.design import DesignOptions, design
from fjrtune.solver.initial import assess
from fjrtune.solver._loop_data import LoopData
from fjrtune.solver.multistart import STEP_CAPS, recipes, search
from fjrtune.solver.plants import benchmark_family, random_family, random_spec
from fjrtune.solver.specs import Spec
from fjrtune.solver.result import StartOutcome, Status, SynthesisResult
from fjrtune.solver.synthesis import synthesize

# The paper's margins (docs/method.md): g_m = 2, phi_m = 28.955 deg -> sigma = 1, r_m = 0.5.
SPEC = Spec(gm=2.0, pm_deg=28.955, mt=1.3)


@pytest.fixture(scope="module")
def frf():
    return benchmark_family(n_freq=100)[1]


@pytest.fixture(scope="module")
def found(frf):
    # budget_s: every start runs to convergence however loaded the machine (under a heavy load the
    # default 5 s budget stops starts early, and their zetas then depend on the load)
    return search(frf, SPEC, Structure(), budget_s=600.0)


def test_every_start_is_recorded_and_the_best_wins(frf, found):
    names = [o.name for o in found.starts]
    assert names[0] == "automatic" and {"heuristic", "model"} <= set(names)
    feasible = [o.zeta_rad_s for o in found.starts if o.zeta_rad_s > 0]
    assert found.feasible and found.zeta_rad_s == pytest.approx(max(feasible), rel=1e-7)
    # at least as good as one descent from the automatic start (that descent is the first start)
    single = synthesize(frf, SPEC, Structure())
    assert found.zeta_rad_s >= single.zeta_rad_s * (1 - 1e-4)
    assert found.starts[0].zeta_rad_s == pytest.approx(single.zeta_rad_s, rel=1e-4)


def test_result_does_not_depend_on_scheduling(frf, found):
    # Every subproblem is solved afresh and no start is stopped for being behind: worker
    # processes and one-after-the-other in this process give the same winner (to the solver's
    # tolerance).
    again = search(frf, SPEC, Structure(), parallel=False, budget_s=600.0)
    assert again.zeta_rad_s == pytest.approx(found.zeta_rad_s, rel=1e-4)
    np.testing.assert_allclose(again.controller.num, found.controller.num, rtol=1e-3)
    winner = [o.name for o in found.starts if o.zeta_rad_s == found.zeta_rad_s]
    assert [o.name for o in again.starts if o.zeta_rad_s == again.zeta_rad_s] == winner
    assert [o.name for o in again.starts] == [o.name for o in found.starts]
    # in the workers too, each of a baseline's descents starts from its design (not another's)
    by_name = {o.name: o for o in found.starts}
    for name in ("heuristic", "model"):
        for cap in STEP_CAPS:
            np.testing.assert_array_equal(by_name[f"{name}, steps {cap:g}"].initial.num, by_name[name].initial.num)
    assert not np.array_equal(by_name["heuristic"].initial.num, by_name["model"].initial.num)


def test_every_start_reaches_what_its_descent_alone_reaches():
    # Each recorded zeta is that of the start's descent run on its own here (the baselines'
    # controllers designed here, every step cap), so the worker processes, the baselines designed
    # once and handed to their variants, and the order of finishing change nothing; the winner is
    # the best of them. A three-mass family (tests/test_synthesis_property.py's three_mass seed 11,
    # on 60 lines) whose starts end at several optima (zeta 19.7-26.2 rad/s), so a variant that
    # started from another controller, or a winner taken otherwise, would show.
    rng = np.random.default_rng(11)
    _, frf = random_family(rng, "three_mass", n_freq=60, ts_s=0.001)
    spec = random_spec(rng, frf, sigma=1.19)
    structure = Structure(qn=2, qd=2)
    pole = 0.5 * np.pi / 0.001  # design()'s bound for the 1 kHz drive
    found = search(frf, spec, structure, budget_s=600.0, max_pole_rad_s=pole)
    loop = LoopData.build(frf, structure)
    plan, _ = recipes(frf, spec, structure, loop=loop, max_pole_rad_s=pole)
    design_of = {"heuristic": baselines.heuristic, "model": baselines.model_based}
    alone = {}
    for r in plan:
        c = r.controller if r.controller is not None else design_of[r.name](frf, spec, structure).controller
        start = assess(loop, spec, c, r.name)
        alone[r.label] = synthesize(frf, spec, structure, start, loop=loop, step_cap=r.step_cap, max_pole_rad_s=pole).zeta_rad_s
    assert [o.name for o in found.starts] == list(alone)
    for o in found.starts:
        assert o.zeta_rad_s == pytest.approx(alone[o.name], rel=1e-9), o.name
    assert max(alone.values()) > 1.05 * min(alone.values())  # the case tells starts apart
    assert found.zeta_rad_s == max(alone.values())


def test_a_baseline_is_designed_once_for_all_its_step_caps(frf, monkeypatch):
    calls = {"heuristic": 0, "model_based": 0}

    def counted(name):
        original = getattr(baselines, name)

        def wrapper(*args, **kwargs):
            calls[name] += 1
            return original(*args, **kwargs)
        return wrapper

    for name in calls:
        monkeypatch.setattr(baselines, name, counted(name))
    result = search(frf, SPEC, Structure(), parallel=False, budget_s=600.0)  # in this process, where the calls are seen
    assert calls == {"heuristic": 1, "model_based": 1}
    by_name = {o.name: o for o in result.starts}
    for name in ("heuristic", "model"):
        first = by_name[name].initial
        for cap in STEP_CAPS:
            variant = by_name[f"{name}, steps {cap:g}"].initial
            np.testing.assert_array_equal(variant.num, first.num)
            np.testing.assert_array_equal(variant.den, first.den)


def test_a_tie_goes_to_the_first_start_in_plan_order(frf, monkeypatch):
    # Two descents reach the same zeta; the one that comes first in the plan wins, not the one
    # that finished first (here a baseline's variant, run right after its first descent).
    def fake_run(recipe, frf, spec, structure, kwargs, slot, deadline, loops=None, after_iteration=None):
        zeta = 2.0 if recipe.step_cap == STEP_CAPS[0] and recipe.name in ("automatic", "heuristic") else 1.0
        controller = recipe.controller  # a baseline's start is designed before its descents
        outcome = StartOutcome(recipe.name, controller, zeta, Status.CONVERGED, 0.0)
        return SynthesisResult(controller, zeta, True, Status.CONVERGED, None, [], [], 0.0, controller, structure, starts=[outcome])

    monkeypatch.setattr(multistart, "_run", fake_run)
    result = search(frf, SPEC, Structure(), parallel=False, baselines=True)
    order = [o.name for o in result.starts]
    cap = f"steps {STEP_CAPS[0]:g}"
    assert order.index(f"automatic, {cap}") < order.index(f"heuristic, {cap}")
    assert result.zeta_rad_s == 2.0
    assert result.controller is result.starts[order.index(f"automatic, {cap}")].initial


def test_cancel_stops_the_search_and_the_workers_stay_usable(frf, found):
    cancel = threading.Event()
    calls = []

    def first_answer(result):
        calls.append(result.zeta_rad_s)
        cancel.set()  # the tab closes as soon as the first answer is shown

    with pytest.raises(Cancelled):
        search(frf, SPEC, Structure(), cancel=cancel, on_result=first_answer)
    assert len(calls) == 1
    assert search(frf, SPEC, Structure()).zeta_rad_s == pytest.approx(found.zeta_rad_s, rel=1e-4)


def test_first_answer_is_the_given_start_then_only_better_ones(frf, found):
    last = synthesize(frf, SPEC, Structure()).controller
    tighter = Spec(gm=2.0, pm_deg=28.955, mt=1.25)
    seen = []
    result = search(frf, tighter, Structure(), initial=last, on_result=lambda r: seen.append(r.zeta_rad_s), budget_s=600.0)
    assert result.starts[0].name == "last design"
    assert seen and seen[0] == pytest.approx(result.starts[0].zeta_rad_s, rel=1e-7)
    assert all(b > a for a, b in zip(seen, seen[1:])) and seen[-1] == pytest.approx(result.zeta_rad_s, rel=1e-7)
    # with a given start the lead starts are screened in a worker process: the same starts and
    # winner as when everything runs here
    here = search(frf, tighter, Structure(), initial=last, parallel=False, budget_s=600.0)
    assert [o.name for o in here.starts] == [o.name for o in result.starts]
    assert here.zeta_rad_s == pytest.approx(result.zeta_rad_s, rel=1e-4)


def test_design_records_every_start_in_the_gains_file(frf):
    d = design(frf, DesignOptions(spec=SPEC))
    starts = d.gains().to_dict()["achieved"]["starts"]
    assert [s["name"] for s in starts] == [o.name for o in d.synthesis.starts]
    assert max(s["zeta_rad_s"] for s in starts) == pytest.approx(d.synthesis.zeta_rad_s, rel=1e-7)
    assert all(s["status"] in {"converged", "abandoned", "iteration_limit", "time_budget", "infeasible", "rejected", "solver_failed"} for s in starts)


def test_each_design_shown_is_previewed_first_without_its_drive(frf, found):
    # design(on_preview=...): every design handed to on_progress comes first as a DesignPreview
    # (the plots need no more) with the same controller and analysis, and no drive's controller
    last = synthesize(frf, SPEC, Structure()).controller
    tighter = Spec(gm=2.0, pm_deg=28.955, mt=1.25)
    events = []
    final = design(frf, DesignOptions(spec=tighter, budget_s=600.0), initial=last,
                   on_progress=lambda d: events.append(("design", d)), on_preview=lambda p: events.append(("preview", p)))
    kinds = [k for k, _ in events]
    assert kinds and kinds == ["preview", "design"] * (len(kinds) // 2)
    for (_, p), (_, d) in zip(events[::2], events[1::2]):
        assert p.drive_pending and p.discrete is None and not getattr(d, "drive_pending", False)
        assert p.controller is d.controller and p.analysis is d.analysis and p.zeta_rad_s == d.zeta_rad_s
        assert d.discrete is not None and d.discrete.ts_s == d.options.ts_s
    assert events[-1][1].zeta_rad_s == pytest.approx(final.zeta_rad_s, rel=1e-12)


def test_a_preview_cancelled_is_not_finished(frf):
    # the tab moves on while its first answer is drawn: the drive's part is not made for it
    cancel = threading.Event()
    events = []

    def preview(p):
        events.append("preview")
        cancel.set()

    with pytest.raises(Cancelled):
        design(frf, DesignOptions(spec=SPEC), cancel=cancel, on_progress=lambda d: events.append("design"), on_preview=preview)
    assert events == ["preview"]


def test_the_points_are_made_once_per_data_object(frf):
    # a slider step searches the same data again: its descents' points (and a worker's unpacked
    # copy) are the ones made before; a new object with the same values gets its own, equal ones
    structure = Structure()
    first = multistart._loops(frf, structure, {})
    assert multistart._loops(frf, structure, {}) is first
    assert multistart._token(frf) == multistart._token(frf)
    copy = type(frf).from_arrays([c.freq_hz.copy() for c in frf.configs], [c.response.copy() for c in frf.configs],
                                 names=list(frf.names), thetas=[c.theta for c in frf.configs])
    other = multistart._loops(copy, structure, {})
    assert other is not first and multistart._token(copy) != multistart._token(frf)
    np.testing.assert_array_equal(other[0].omega_rad_s, first[0].omega_rad_s)
    np.testing.assert_array_equal(other[0].gn_row, first[0].gn_row)
    # the per-spec rows a kept LoopData gathers are dropped past a bound, not kept for every spec
    for k in range(_loop_data._SPEC_ROWS_KEPT + 1):
        first[0].abs_w_t(Spec(mt=1.2 + 0.01 * k))
    assert len(first[0]._spec_cache) > _loop_data._SPEC_ROWS_KEPT
    multistart._loops(frf, structure, {})
    assert len(first[0]._spec_cache) == 0


def test_a_search_of_the_same_data_again_gives_the_same_design(frf, found):
    # what the second search takes from the first (its points, the workers' unpacked data and
    # model fit) changes nothing: the same winner, to the last bit
    again = search(frf, SPEC, Structure(), budget_s=600.0)
    assert again.zeta_rad_s == found.zeta_rad_s
    np.testing.assert_array_equal(again.controller.num, found.controller.num)
    np.testing.assert_array_equal(again.controller.den, found.controller.den)


def _worker_niceness() -> list[int]:
    """The niceness of each of the pool's worker processes, relative to this process."""
    import os

    pids = list(multistart._pool._processes)
    return [os.getpriority(os.PRIO_PROCESS, pid) - os.getpriority(os.PRIO_PROCESS, 0) for pid in pids]


def test_workers_run_at_the_callers_priority_unless_the_caller_asks_to_be_preferred(frf, monkeypatch):
    """A command-line or API search's workers compete for the CPU as the caller does (niced, a
    busy machine starved them until the time budget cut their descents); the dashboard asks for
    its server's first answer to come first (prefer_caller), and the pool is started again at
    that niceness by the next search, with the same design."""
    monkeypatch.setattr(multistart, "_worker_nice", 0)
    monkeypatch.setattr(multistart, "_hold_s", 0.0)  # prefer_caller sets it too: restored after
    r0 = search(frf, SPEC, Structure(), budget_s=600.0)
    assert set(_worker_niceness()) == {0}
    pool = multistart._pool
    multistart.prefer_caller(7)
    r1 = search(frf, SPEC, Structure(), budget_s=600.0)
    assert multistart._pool is not pool and set(_worker_niceness()) == {7}
    assert r1.zeta_rad_s == r0.zeta_rad_s
    np.testing.assert_array_equal(r1.controller.num, r0.controller.num)
    multistart.prefer_caller(0)
    search(frf, SPEC, Structure(), budget_s=600.0)
    assert set(_worker_niceness()) == {0}


TIGHTER = Spec(gm=SPEC.gm + 0.05, pm_deg=SPEC.pm_deg, mt=SPEC.mt)


def _timed_search(frf, start, monkeypatch, cores: int, cancel_at_answer: bool = False):
    """A search given ``start`` (the found design), on a slightly tighter spec, with
    prefer_caller's hold at 1 s on a machine of ``cores`` cores (two workers): (the time of the
    first answer, of the first job sent to the workers or None, the result or the exception)."""
    monkeypatch.setattr(multistart, "_hold_s", 1.0)
    monkeypatch.setattr(multistart, "_workers", lambda: 2)
    monkeypatch.setattr(multistart.os, "cpu_count", lambda: cores)
    sent: list[float] = []
    send = multistart._Workers.send

    def timed_send(self, fn, recipe):
        sent.append(time.monotonic())
        return send(self, fn, recipe)

    monkeypatch.setattr(multistart._Workers, "send", timed_send)
    answers: list[float] = []
    cancel = threading.Event()

    def on_result(r):
        answers.append(time.monotonic())
        if cancel_at_answer:
            cancel.set()  # the next slider step withdraws the search while the browser draws

    try:
        out = search(frf, TIGHTER, Structure(), start, budget_s=600.0, cancel=cancel, on_result=on_result)
    except Cancelled as exc:
        out = exc
    return answers[0], (sent[0] if sent else None), out


def test_the_workers_jobs_wait_the_hold_after_the_first_answer_when_they_take_every_core(frf, found, monkeypatch):
    # two workers on two cores: the browser drawing the first answer would share both with them
    answer, first_job, out = _timed_search(frf, found.controller, monkeypatch, cores=2)
    assert out.feasible and first_job is not None
    assert first_job - answer >= 1.0 - 1e-3
    # the same design as a search without the hold: only the jobs' timing changed
    monkeypatch.setattr(multistart, "_hold_s", 0.0)
    plain = search(frf, TIGHTER, Structure(), found.controller, budget_s=600.0)
    assert plain.zeta_rad_s == out.zeta_rad_s
    np.testing.assert_array_equal(plain.controller.num, out.controller.num)


def test_nothing_is_held_when_a_core_is_left_free(frf, found, monkeypatch):
    answer, first_job, out = _timed_search(frf, found.controller, monkeypatch, cores=8)
    assert out.feasible and first_job is not None
    assert first_job - answer < 1.0  # sent at once (milliseconds), not after the 1 s hold


def test_a_search_cancelled_during_the_hold_sends_no_job(frf, found, monkeypatch):
    answer, first_job, out = _timed_search(frf, found.controller, monkeypatch, cores=2, cancel_at_answer=True)
    assert isinstance(out, Cancelled) and first_job is None
