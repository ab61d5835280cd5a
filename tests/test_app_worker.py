"""The dashboard's newest-request-wins worker, with a real slow function (no mocks)."""

import threading
import time

from fjrtune.app.worker import LatestWorker


class SlowSquare:
    """Squares its argument after a sleep; records calls and the peak number running at once."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.calls: list[int] = []
        self.running = 0
        self.peak = 0
        self.lock = threading.Lock()

    def __call__(self, x: int) -> int:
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
