"""The dashboard's newest-request-wins worker, with a real slow function (no mocks), and a tab's
design cancelled when its websocket closes."""

import asyncio
import threading
import time

import msgspec
import viser
from websockets.asyncio.client import connect

from e2e import free_port, wait_until  # the tests' server helpers
from fjrtune.app import design_service
from fjrtune.app.gui_notify import guarded
from fjrtune.app.dashboard import Dashboard
from fjrtune.app.datasets import load_datasets
from fjrtune.app.design_service import run_design
from fjrtune.solver.frf import FRFData
from fjrtune.app.worker import LatestWorker
from fjrtune.solver.cancel import Cancelled


class SlowSquare:
    """Squares its argument after a sleep; records calls and the peak number running at once."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.calls: list[int] = []
        self.running = 0
        self.peak = 0
        self.lock = threading.Lock()

    def __call__(self, x: int, cancel: threading.Event | None = None) -> int:
        with self.lock:
            self.calls.append(x)
            self.running += 1
            self.peak = max(self.peak, self.running)
        time.sleep(self.seconds)
        with self.lock:
            self.running -= 1
        if x < 0:
            raise ValueError(f"negative input {x}")
        return x * x


def make(fn):
    results, errors, busy = [], [], []
    worker = LatestWorker(fn, lambda r, y: results.append((r, y)), lambda r, e: errors.append((r, str(e))), busy.append)
    return worker, results, errors, busy


def test_stale_requests_are_dropped_and_the_newest_result_arrives():
    fn = SlowSquare(0.2)
    worker, results, errors, busy = make(fn)
    try:
        worker.submit(1)
        time.sleep(0.05)  # 1 is running now
        # A burst from concurrent callbacks, as viser's thread pool delivers them.
        threads = [threading.Thread(target=worker.submit, args=(k,)) for k in range(2, 10)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        worker.submit(10)
        assert worker.busy
        assert worker.wait_idle(5.0)
    finally:
        worker.stop()
    # 1 was running (and is stale when it ends), 2..9 were replaced before starting, 10 ran.
    assert fn.calls == [1, 10]
    assert results == [(10, 100)]
    assert errors == []
    assert fn.peak == 1
    assert busy[0] is True and busy[-1] is False


def test_one_at_a_time_under_a_flood_and_last_wins():
    fn = SlowSquare(0.03)
    worker, results, _, _ = make(fn)
    try:
        for k in range(60):
            worker.submit(k)
            time.sleep(0.005)
        assert worker.wait_idle(10.0)
    finally:
        worker.stop()
    assert fn.peak == 1
    assert len(fn.calls) < 60  # stale requests never ran
    assert fn.calls == sorted(fn.calls)  # newest first, never an old one after a newer one
    assert results[-1] == (59, 59 * 59)
    assert all(y == r * r for r, y in results)


def test_an_exception_is_reported_and_the_worker_keeps_serving():
    fn = SlowSquare(0.01)
    worker, results, errors, _ = make(fn)
    try:
        worker.submit(-3)
        assert worker.wait_idle(5.0)
        worker.submit(4)
        assert worker.wait_idle(5.0)
    finally:
        worker.stop()
    assert errors == [(-3, "negative input -3")]
    assert results == [(4, 16)]


def test_a_failing_result_callback_does_not_kill_the_worker(capsys):
    fn = SlowSquare(0.0)
    seen = []

    def on_result(request, result):
        if request == 1:
            raise RuntimeError("callback broke")
        seen.append(result)

    worker = LatestWorker(fn, on_result, lambda r, e: None)
    try:
        worker.submit(1)
        assert worker.wait_idle(5.0)
        worker.submit(3)
        assert worker.wait_idle(5.0)
    finally:
        worker.stop()
    assert seen == [9]
    assert "callback broke" in capsys.readouterr().err


class Cancellable:
    """Odd inputs run until their cancel token is set (then raise Cancelled, as the solver does)
    or 10 s; even inputs return at once."""

    def __init__(self) -> None:
        self.started = threading.Event()
        self.finished: list[int] = []

    def __call__(self, x: int, cancel: threading.Event) -> int:
        self.started.set()
        if x % 2 and cancel.wait(10.0):
            raise Cancelled("cancelled")
        self.finished.append(x)
        return x


def test_a_newer_request_cancels_the_running_one():
    fn = Cancellable()
    worker, results, errors, _ = make(fn)
    try:
        worker.submit(1)
        assert fn.started.wait(5.0)
        worker.submit(2)  # 1 is running: its token is set, it stops instead of running to the end
        assert worker.wait_idle(5.0)
    finally:
        worker.stop()
    assert worker.cancelled == 1
    assert fn.finished == [2] and results == [(2, 2)] and errors == []


def test_withdraw_cancels_the_running_request_and_the_worker_serves_the_next():
    fn = Cancellable()
    worker, results, errors, busy = make(fn)
    try:
        worker.withdraw()  # idle: nothing to cancel, and nothing left to wait for
        assert worker.wait_idle(5.0) and not worker.busy
        worker.submit(5)
        assert fn.started.wait(5.0)
        worker.withdraw()  # 5 is running: it stops, and neither a result nor an error is delivered
        assert worker.wait_idle(5.0)
        assert worker.cancelled == 1 and fn.finished == [] and results == [] and errors == []
        worker.submit(4)
        assert worker.wait_idle(5.0)
    finally:
        worker.stop()
    assert results == [(4, 4)] and errors == [] and busy[-1] is False


def test_stop_cancels_the_running_request_and_the_thread_ends():
    fn = Cancellable()
    worker, results, errors, busy = make(fn)
    worker.submit(7)
    assert fn.started.wait(5.0)
    worker.stop(timeout=None)
    assert not worker.alive
    assert worker.cancelled == 1 and fn.finished == [] and results == [] and errors == []


# --- a tab's design is cancelled when the tab closes ------------------------------------------


CAMERA = {  # what viser's client sends first; the server sets the tab up on it
    "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [3.0, 0.0, 1.0], "fov": 1.0,
    "near": 0.01, "far": 100.0, "image_height": 600, "image_width": 800, "look_at": [0.0, 0.0, 0.0],
    "up_direction": [0.0, 0.0, 1.0],
}


async def serve_tab_until(app: Dashboard, predicate, timeout: float, received: list | None = None):
    """Open a tab on the dashboard's websocket as viser's client does, read what the server sends
    (as a browser would) until ``predicate()`` holds, and close the tab; the tab's session then.
    ``received`` gets every frame."""
    protocol = f"viser-v{viser.__version__}"
    url = f"ws://127.0.0.1:{app.server.get_port()}"
    async with connect(url, subprotocols=[protocol], max_size=None) as ws:
        await ws.send(msgspec.msgpack.encode(CAMERA))
        end = time.monotonic() + timeout
        while not predicate():
            assert time.monotonic() < end, f"timed out after {timeout} s"
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.05)
            except TimeoutError:
                continue
            if received is not None:
                received.append(frame)
        return next(iter(app.sessions.values()), None)


def frame_messages(frame: bytes) -> list[dict]:
    """The messages of one of viser's websocket frames (viser/infra/_infra.py, _message_producer:
    8 bytes the msgpack's size, 8 bytes its zstd-compressed size, the compressed msgpack, then raw
    binary buffers)."""
    import zstandard

    size, compressed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + compressed], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


class PausingToken:
    """A cancel token for the real solver that holds the design at its third check (after the
    first subproblem) until the test lets it go on, so the tab closes while its design runs."""

    def __init__(self, inner: threading.Event) -> None:
        self.inner = inner
        self.checks = 0
        self.mid_design = threading.Event()
        self.go_on = threading.Event()

    def is_set(self) -> bool:
        self.checks += 1
        if self.checks == 3:
            self.mid_design.set()
            self.go_on.wait(60.0)
        return self.inner.is_set()


def test_closing_the_tab_cancels_its_running_design(monkeypatch):
    tokens: list[PausingToken] = []
    raised: list[BaseException] = []

    def run_design_paused(request, cancel=None, progress=None, frf=None, incumbent=None):
        tokens.append(PausingToken(cancel))
        try:
            return run_design(request, cancel=tokens[-1], progress=progress, frf=frf, incumbent=incumbent)
        except BaseException as exc:
            raised.append(exc)
            raise

    monkeypatch.setattr(design_service, "run_design", run_design_paused)  # the tab's worker runs this
    data = load_datasets()
    # data no design cache has seen: a copy of the bundled joint 3, so designed as measured (a
    # bundled one would be designed on its effective plant, which the cache may hold already)
    fresh = FRFData(data[3].configs, data[3].metadata, data[3].source)
    app = Dashboard({3: fresh}, port=free_port(), show_robot=False)
    try:
        # the tab closes (its websocket) once its design is held mid-way
        session = asyncio.run(serve_tab_until(app, lambda: tokens and tokens[0].mid_design.is_set(), 60))
        wait_until(lambda: session.closing.is_set(), 30, "the disconnect callback")
        assert not app.sessions
        assert tokens[0].inner.is_set(), "closing the tab did not cancel its design"
        tokens[0].go_on.set()
        assert session.worker.join(30), "the tab's worker thread did not end"
        # the design stopped at the check it was held in: no further subproblem, no result
        assert [type(e) for e in raised] == [Cancelled]
        assert tokens[0].checks == 3
        assert session.worker.cancelled == 1 and session.state.outcome is None
    finally:
        for t in tokens:
            t.go_on.set()
        app.stop()


def test_a_new_design_withdraws_the_running_whole_arm_check(monkeypatch):
    # The whole-arm check of the last designs runs in the server's process; when the next design
    # starts it is stale, and it would take the CPU that design's first answer needs. Here each
    # check is held until it is cancelled, so it is surely running when the design starts.
    from fjrtune.app import dashboard

    calls: list = []
    cancelled: list = []  # (which check, the tab's redraws when it was cancelled)
    sessions: list = []

    def run_coupled_held(request, cancel=None):
        calls.append(request)
        if cancel.wait(60):
            cancelled.append((len(calls), sessions[0].draws if sessions else None))
            raise Cancelled("cancelled")
        raise AssertionError("the whole-arm check was not cancelled")

    monkeypatch.setattr(dashboard, "run_coupled", run_coupled_held)  # the tab's coupled worker runs this
    data = load_datasets()
    fresh = FRFData(data[3].configs, data[3].metadata, data[3].source)  # designed as measured
    app = Dashboard({3: fresh}, port=free_port(), show_robot=False)
    try:
        state: dict = {}

        def scenario() -> bool:
            if not app.sessions or not calls:
                return False  # the tab's first design, then its whole-arm check, running (held)
            session = next(iter(app.sessions.values()))
            if "draws" not in state:
                sessions.append(session)
                state["draws"] = session.draws
                session.mt.value = round(session.mt.value + 0.05, 2)  # a spec no design has had
                session.request_design()  # the next design: the running check is withdrawn at once
            # and a new one asked for when that design has ended
            return bool(cancelled) and len(calls) >= 2 and not session.worker.busy

        asyncio.run(serve_tab_until(app, scenario, 120))
        # withdrawn before the new design drew anything (a check superseded only by the next
        # one, at the design's end, would be cancelled after that design's redraws)
        assert cancelled[0] == (1, state["draws"])
        assert sessions[0].draws > state["draws"]  # and the new design was drawn
    finally:
        app.stop()


def test_a_draw_on_a_tab_that_has_gone_is_not_reported_as_an_error():
    # viser warns when a handle writes to a disconnected client (viser/infra/_async_message_buffer.py,
    # the text below); with warnings as errors (this suite) a late result drawn as its tab closed
    # raised it from draw() and printed a traceback (seen once in .ci/run). Any other exception is
    # still shown to the user.
    shown = []

    class Session:
        def notify_error(self, title, exc):
            shown.append((title, type(exc).__name__))

    def raising(exc):
        @guarded("Drawing")
        def draw(self):
            raise exc
        return draw

    gone = UserWarning("Queued a GuiUpdateMessage on a closed connection (e.g. via a handle owned by a disconnected "
                       "client, or after the server stopped); it will never be delivered.")
    assert raising(gone)(Session()) is None and shown == []
    raising(UserWarning("something else"))(Session())
    raising(RuntimeError("boom"))(Session())
    assert shown == [("Drawing", "UserWarning"), ("Drawing", "RuntimeError")]


def test_the_ui_layer_runs_the_workers_deliveries_on_the_event_loop_in_order():
    # Workers compute; what they deliver is drawn on viser's event loop (app/ui_layer.py), one
    # delivery after the other, and the worker goes on only when its value has been drawn.
    from fjrtune.app.ui_layer import UiLayer

    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    try:
        ui = UiLayer(loop)
        seen: list = []

        def draw(value):
            seen.append((value, threading.current_thread() is thread))
            return value * 2

        worker = LatestWorker(lambda request, cancel: request, ui.deliver(lambda req, res: draw(res)), lambda req, exc: None)
        for k in range(3):
            worker.submit(k)
            assert worker.wait_idle(10)
        assert seen == [(0, True), (1, True), (2, True)]
        assert ui.call(draw, 5) == 10  # the drawing code's value comes back to the caller
        ui.close()
        assert ui.call(draw, 6) is None and seen[-1] == (5, True)  # a closed tab draws nothing
        worker.stop()
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(5)
        loop.close()


def test_the_steps_figure_is_not_sent_with_the_design_it_follows():
    # docs/speed.md: a design's five plots, its table and status go in one frame, sent at once; the
    # Steps tab's figure (built in milliseconds since it is plain dicts) is asked for only once
    # viser has taken that frame, so it never joins its own design's frame. (It may share a later
    # design's frame: the multi-start's next answer can come while the steps are computed.)
    data = load_datasets()
    fresh = FRFData(data[3].configs, data[3].metadata, data[3].source)  # designed as measured
    app = Dashboard({3: fresh}, port=free_port(), show_robot=False)
    frames: list[bytes] = []
    try:
        def drawn() -> bool:
            session = next(iter(app.sessions.values()), None)
            return (session is not None and session.draws > 0 and not session.worker.busy
                    and session.time_tab.drawn is session.state.outcome)

        session = asyncio.run(serve_tab_until(app, drawn, 180, frames))
        plots = {session.fig_loop._impl.uuid: "loop", session.fig_closed._impl.uuid: "closed",
                 session.fig_nyquist._impl.uuid: "nyquist", session.fig_zeta._impl.uuid: "zeta",
                 session.fig_controller._impl.uuid: "controller", session.time_tab.fig._impl.uuid: "steps"}
        figures = [{plots[m["uuid"]]: m["updates"]["_plotly_json_str"] for m in frame_messages(frame)
                    if m.get("type") == "GuiUpdateMessage" and m.get("uuid") in plots and "_plotly_json_str" in m["updates"]}
                   for frame in frames]
        # the frame that put the design shown on the page, and the one with its steps
        design = next(i for i, f in enumerate(figures) if f.get("loop") == session.fig_loop._plotly_json_str)
        steps = next(i for i, f in enumerate(figures) if f.get("steps") == session.time_tab.fig._plotly_json_str)
        assert {"loop", "closed", "nyquist", "zeta", "controller"} <= set(figures[design]), set(figures[design])
        assert steps > design
    finally:
        app.stop()
