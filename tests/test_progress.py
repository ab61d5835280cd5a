"""Progress of what the user waits for (issue 22, item 4): the commands' lines on stderr and the
dashboard's account of the arm's first defaults.

The commands run for real, on their cheapest variants (fewer configurations, a short multisine
protocol, few joints to design); stdout must be the same with and without progress. The counts
are known answers: the number of joints designed, of drums in the task (4, static_data/drums.json),
of multisine experiments (configurations x blocks x 7 joints).
"""

from __future__ import annotations

import html
import io
import json
import re
from types import SimpleNamespace

import pytest

from fjrtune.app import coupled, robot_commands
from fjrtune.app.gui_arm import ArmCheckMixin
from fjrtune.app.gui_design import DesignMixin
from fjrtune.app.progress import Progress
from fjrtune.robot import controllers
from fjrtune.robot import coupled_measurement as cm
from fjrtune.solver.gains import gains_set_to_dict
from fjrtune.solver.methods import METHODS
from fjrtune.solver.multiloop import MAX_SWEEPS

COUNTED = re.compile(r"^(?P<label>.+?): (?P<what>[^:]+): (?P<done>\d+)/(?P<total>\d+)$")
DRUMS = 4  # static_data/drums.json: D1..D4
SISO = "joints designed on their bundled FRFs"
SWEEP = re.compile(rf"^sweep (\d+) of at most {MAX_SWEEPS} on the effective plants$")


def counts(err: str, label: str, what: str) -> list[tuple[int, int]]:
    """(done, total) of every line ``<label>: <what>: k/n`` on stderr, in order."""
    out = []
    for line in err.splitlines():
        m = COUNTED.match(line)
        if m and m["label"] == label and m["what"] == what:
            out.append((int(m["done"]), int(m["total"])))
    return out


def sweeps(err: str, label: str) -> dict[int, list[tuple[int, int]]]:
    """Per sweep of the loop closing, its counts."""
    found: dict[int, list[tuple[int, int]]] = {}
    for line in err.splitlines():
        m = COUNTED.match(line)
        if m and m["label"] == label and (s := SWEEP.match(m["what"])):
            found.setdefault(int(s.group(1)), []).append((int(m["done"]), int(m["total"])))
    return found


def rising_to_total(steps: list[tuple[int, int]], total: int) -> None:
    """Counts of one total that grow strictly and end at total/total."""
    assert steps, "no progress lines"
    assert {n for _, n in steps} == {total}, steps
    done = [k for k, _ in steps]
    assert done == sorted(set(done)) and done[-1] == total, steps


def without_wall_time(text: str) -> str:
    """``text`` without the real-time factor, the one figure of a report that depends on the machine."""
    return re.sub(r"real-time factor [0-9.]+x", "real-time factor ...", text)


def silent(*_args, **_kwargs):
    """A Progress that says nothing: the commands' stdout without progress, to compare."""
    return Progress("", stream=io.StringIO(), bar=False)


# --- the Progress object ------------------------------------------------------------------------


def test_plain_lines_every_tenth_and_the_last():
    stream = io.StringIO()
    with Progress("measure: all joints", stream=stream) as p:  # a StringIO is no terminal: plain lines
        assert not p.bar
        p("starting")
        for k in range(1, 225):
            p("multisine experiments simulated", k, 224)
        p("done")
    lines = stream.getvalue().splitlines()
    # a line where 10 k // 224 grows: k = ceil(224 m / 10) for m = 1..9, and 224
    done = [23, 45, 68, 90, 112, 135, 157, 180, 202, 224]
    assert lines == (["measure: all joints: starting"]
                     + [f"measure: all joints: multisine experiments simulated: {k}/224" for k in done]
                     + ["measure: all joints: done"])


def test_a_count_of_ten_or_fewer_tells_every_step():
    stream = io.StringIO()
    p = Progress("compare: fjrtune", stream=stream)
    for k in range(1, 8):
        p(SISO, k, 7)
    assert counts(stream.getvalue(), "compare: fjrtune", SISO) == [(k, 7) for k in range(1, 8)]


def test_a_terminal_gets_a_bar(capsys):
    stream = io.StringIO()
    with Progress("compare: heuristic", stream=stream, bar=True) as p:
        for k in range(1, DRUMS + 1):
            p("drums played", k, DRUMS)
        p("a line of its own")
    text = stream.getvalue()
    assert "compare: heuristic: drums played: 100%" in text and f"{DRUMS}/{DRUMS}" in text
    assert text.rstrip().endswith("compare: heuristic: a line of its own")  # after the bar, not in it
    assert capsys.readouterr() == ("", "")  # nothing on the real stdout or stderr


# --- the commands -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def heuristic_gains(tmp_path_factory):
    """A gains set of joints 1, 2, 4 and 7 from the heuristic's coupled-aware defaults (the
    process cache of design_arm, shared with test_compare): simulate designs joints 3, 5 and 6."""
    path = tmp_path_factory.mktemp("gains") / "four.json"
    designs = controllers.design_arm("heuristic").designs
    path.write_text(json.dumps(gains_set_to_dict({j: designs[j].gains() for j in (1, 2, 4, 7)})), encoding="utf-8")
    return path


def test_simulate_tells_the_designs_and_the_drums(heuristic_gains, capsys, monkeypatch):
    argv = ["simulate", "--gains", str(heuristic_gains), "--method", "heuristic"]
    assert robot_commands.run(argv) == 0
    out, err = capsys.readouterr()
    label = "simulate: gains"
    assert f"{label}: joints 3, 5, 6 not in '{heuristic_gains}': designing them with method heuristic" in err
    assert counts(err, label, SISO) == [(1, 3), (2, 3), (3, 3)]
    found = sweeps(err, label)
    n = int(re.search(rf"^{label}: loops closed in (\d+) sweeps? \((not )?converged\), stable together", err, re.M).group(1))
    assert sorted(found) == list(range(1, n + 1)), found
    for steps in found.values():
        rising_to_total(steps, 3)
    assert counts(err, label, "drums played") == [(k, DRUMS) for k in range(1, DRUMS + 1)]
    # stdout is the report alone, as without progress
    assert "drums played" not in out and "designed" not in out
    monkeypatch.setattr(robot_commands, "Progress", silent)
    assert robot_commands.run(argv) == 0
    quiet_out, quiet_err = capsys.readouterr()
    assert without_wall_time(quiet_out) == without_wall_time(out) and quiet_err == ""


def test_compare_tells_each_method_its_designs_and_drums(capsys, monkeypatch):
    # Designs already made in this process (test_compare's, or simulate's) are reused and say so;
    # the others are made here and counted. The scheduled column is compare's default (degree 1).
    made = {m for m in METHODS if (m, controllers.DRIVE_TS_S) in controllers._ARM_CACHE}
    scheduled_made = (1, controllers.DRIVE_TS_S) in controllers._SCHEDULED_CACHE
    assert robot_commands.run(["compare"]) == 0
    out, err = capsys.readouterr()
    label = f"compare: {robot_commands.SCHEDULED_LABEL}"
    if scheduled_made:
        assert f"{label}: the arm's scheduled designs made earlier in this process reused" in err
        assert not counts(err, label, "joints scheduled on their effective plants")
    else:
        assert counts(err, label, "joints scheduled on their effective plants") == [(k, 7) for k in range(1, 8)]
    assert counts(err, label, "drums played") == [(k, DRUMS) for k in range(1, DRUMS + 1)]
    for method in METHODS:
        label = f"compare: {method}"
        if method in made:
            assert f"{label}: the arm's designs made earlier in this process reused" in err
            assert not counts(err, label, SISO)
        else:
            assert counts(err, label, SISO) == [(k, 7) for k in range(1, 8)]
            found = sweeps(err, label)
            n = int(re.search(rf"^{label}: loops closed in (\d+) sweep", err, re.M).group(1))
            assert sorted(found) == list(range(1, n + 1)), (method, found)
            for steps in found.values():
                rising_to_total(steps, 7)
        assert counts(err, label, "drums played") == [(k, DRUMS) for k in range(1, DRUMS + 1)]
    # the order on stderr: each method's designs, its drums, then its summary line
    order = [line.split(":")[1].strip() for line in err.splitlines() if line.startswith("compare: ")]
    assert [m for k, m in enumerate(order) if k == 0 or order[k - 1] != m] == list(METHODS) + [robot_commands.SCHEDULED_LABEL]
    # stdout: the two tables and each joint's schedule, the same without progress (the designs are cached now)
    assert out.startswith("RMS tracking error") and "acoustic consistency" in out and "drums played" not in out
    # each joint's schedule line, then how fast theta moved along the task for each scheduled joint
    schedules, rates = out.split("theta along the task")
    assert [line.split(":")[0].strip() for line in schedules.splitlines() if line.startswith("  joint ")] == \
        [f"joint {j}" for j in range(1, 8)]
    scheduled = [line.split(":")[0].strip() for line in schedules.splitlines() if line.startswith("  joint ") and ": scheduled" in line]
    assert scheduled and [line.split(":")[0].strip() for line in rates.splitlines() if line.startswith("  joint ")] == scheduled
    monkeypatch.setattr(robot_commands, "Progress", silent)
    assert robot_commands.run(["compare"]) == 0
    assert capsys.readouterr().out == out


SHORT = dict(period_s=2.0, f_min_hz=0.5, n_lines=40, settle_s=1.5)  # as test_robot_coupled_measurement


@pytest.fixture
def short_coupled(monkeypatch):
    """measure --all-joints on a short protocol: 1 block of 7 experiments per configuration."""
    real = cm.measure_coupled

    def short(*args, **kwargs):
        kwargs["options"] = cm.CoupledOptions(n_blocks=1, **SHORT)
        return real(*args, **kwargs)

    monkeypatch.setattr(cm, "measure_coupled", short)


def test_measure_all_joints_in_one_process_tells_every_experiment(short_coupled, tmp_path, capsys):
    # one configuration runs in this process: each of its 7 experiments is told as it ends
    assert robot_commands.run(["measure", "--all-joints", "--configs", "1", "-o", str(tmp_path / "m.csv")]) == 0
    out, err = capsys.readouterr()
    assert counts(err, "measure: all joints", "multisine experiments simulated") == [(k, 7) for k in range(1, 8)]
    assert out.startswith("all joints: 1 configuration ") and len(out.splitlines()) == 1


def test_measure_all_joints_in_worker_processes_counts_to_the_end(short_coupled, tmp_path, capsys):
    # two configurations, one per worker process: the workers' reports come through a queue, and a
    # configuration's result tells its last experiments if their reports are late
    assert robot_commands.run(["measure", "--all-joints", "--configs", "2", "-o", str(tmp_path / "m.csv")]) == 0
    out, err = capsys.readouterr()
    rising_to_total(counts(err, "measure: all joints", "multisine experiments simulated"), 14)
    assert out.startswith("all joints: 2 configurations ") and len(out.splitlines()) == 1


def test_measure_one_joint_tells_its_configurations(tmp_path, capsys):
    assert robot_commands.run(["measure", "--joint", "7", "--configs", "2", "-o", str(tmp_path / "j7.csv")]) == 0
    out, err = capsys.readouterr()
    assert counts(err, "measure: joint 7", "configurations measured") == [(1, 2), (2, 2)]
    assert out.startswith("joint 7: 2 configurations") and len(out.splitlines()) == 1


# --- the dashboard ------------------------------------------------------------------------------


class _Line:
    """A markdown handle that keeps every content it was given."""

    def __init__(self) -> None:
        self.shown: list[str] = []

    @property
    def content(self) -> str:
        return self.shown[-1] if self.shown else ""

    @content.setter
    def content(self, text: str) -> None:
        self.shown.append(text)


class _Tab(DesignMixin, ArmCheckMixin):
    """The parts of a ClientSession the waiting lines use: its status and whole-arm lines, and a
    UI layer that runs what it is handed at once (the test is its only thread)."""

    def __init__(self, method: str) -> None:
        self._closed = False
        self.status_md, self.coupled_md = _Line(), _Line()
        self.progress = SimpleNamespace(visible=True)
        self._loop = SimpleNamespace(call_soon_threadsafe=lambda fn, *args: fn(*args))
        self.ui = SimpleNamespace(call=lambda fn, *args: fn(*args))
        self.state = SimpleNamespace(joint=3, settings={3: SimpleNamespace(method=method)})


def test_defaults_progress_text():
    step = coupled.DefaultsProgress("fjrtune", SISO, 4, 7)
    assert step.text() == ("designing the arm's default controllers (fjrtune, once per server): "
                           "joints designed on their bundled FRFs, 4 of 7")
    assert coupled.DefaultsProgress("model", "how it starts").text().endswith("once per server): how it starts")


def test_the_first_defaults_say_how_far_they_are(monkeypatch):
    # A server's first whole-arm defaults, made here from scratch (the heuristic's, the quickest):
    # the waiting tab's status line and whole-arm line follow them step by step.
    method = "heuristic"
    monkeypatch.setattr(controllers, "_ARM_CACHE", {})
    monkeypatch.setattr(coupled, "_READY", set())
    monkeypatch.setattr(coupled, "_PROGRESS", {})
    monkeypatch.setattr(coupled, "_WATCHERS", {})
    from fjrtune.app.design_service import Waiting

    tab = _Tab(method)
    tab._design_busy(True)
    tab._show_waiting(Waiting(method))  # the design waits for the defaults
    tab._coupled_busy(True)  # and so does a whole-arm check
    coupled.default_controllers(method)
    head = "Waiting for the other joints' designs: "
    # after "Designing…"; the step's text is escaped for markdown (markup.literal)
    status = [html.unescape(s[len(head):-1]) for s in tab.status_md.shown[1:]]
    assert tab.status_md.shown[0] == "Designing…" and all(s.startswith(head) for s in tab.status_md.shown[1:])
    start = f"designing the arm's default controllers ({method}, once per server"
    assert status[0] == f"{start}: 10-40 s): starting"
    assert status[1:8] == [f"{start}): joints designed on their bundled FRFs, {k} of 7" for k in range(1, 8)]
    assert status[8].startswith(f"{start}): the SISO designs are stable together")
    sweep = [s for s in status if "on the effective plants" in s]
    assert sweep[0] == f"{start}): sweep 1 of at most {MAX_SWEEPS} on the effective plants, 1 of 7"
    assert f"{start}): sweep 1 of at most {MAX_SWEEPS} on the effective plants, 7 of 7" in sweep
    assert status[-2].startswith(f"{start}): loops closed in ")
    assert status[-1] == f"the arm's default controllers ({method}) are designed"
    arm = tab.coupled_md.shown
    assert [html.unescape(a.removeprefix("**Whole arm:** computing…; ")) for a in arm] == status
    # the design comes back: the status line is the tab's again, and the watch has ended
    tab._design_busy(False)
    tab._coupled_busy(False)
    assert tab._stop_waiting_line is None and tab._stop_coupled_wait is None and coupled._WATCHERS == {}
    # a later wait (another tab, the same method) finds them made: one line, no watch
    late = _Tab(method)
    late._show_waiting(Waiting(method))
    assert [html.unescape(s) for s in late.status_md.shown] == [f"{head}the arm's default controllers ({method}) are designed…"]
    assert coupled._WATCHERS == {}


def test_a_step_reaches_the_page_through_the_event_loop_without_waiting_for_it():
    # ui_poster queues the step on viser's event loop (here a loop of our own in a thread) and
    # returns at once; the tab's UI layer runs it there, and nothing once the tab has closed.
    import asyncio
    import threading

    from fjrtune.app.gui_notify import ui_poster
    from fjrtune.app.ui_layer import UiLayer

    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    try:
        ui = UiLayer(loop)
        post = ui_poster(loop, ui)
        ran = threading.Event()
        where: list[bool] = []
        post(lambda: (where.append(threading.current_thread() is thread), ran.set()))
        assert ran.wait(10) and where == [True]
        ui.close()
        closed = threading.Event()
        post(closed.set)
        done = threading.Event()
        loop.call_soon_threadsafe(done.set)  # runs after the post: the loop is first in, first out
        assert done.wait(10) and not closed.is_set()
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(10)
        loop.close()
    post(closed.set)  # a stopped loop: nothing, no error
    assert not closed.is_set()
