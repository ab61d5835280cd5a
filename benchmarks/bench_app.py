"""Time from a slider move in the browser to updated plots, on a bundled joint.

Starts the dashboard on a free loopback port, opens it in headless Chromium (Debian's package,
via Playwright), moves the ``g_m`` slider one step at a time with the keyboard and measures

- server: key press -> the tab's plots and table redrawn on the server (design included),
- browser: key press -> the open-loop Bode plot in the page showing new data.

Each step is a new spec, so nothing comes from the design cache. Target: <= 0.5 s.

Run: python benchmarks/bench_app.py [--joint 3] [--steps 8]
"""

from __future__ import annotations

import argparse
import socket
import statistics
import time

from playwright.sync_api import sync_playwright

from fjrtune.app.dashboard import Dashboard
from fjrtune.app.state import TuneSettings, design_one, load_datasets

CHROMIUM = "/usr/lib/chromium/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--disable-quic"]
SIGNATURE = """() => Array.from(document.querySelectorAll('.js-plotly-plot')).filter(gd => gd.offsetParent !== null)
    .map(gd => (gd._fullData || []).reduce((acc, tr) => acc + Array.from(tr.y || []).reduce((a, v) => a + (Number.isFinite(v) ? Math.abs(v) : 0), 0), 0))"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait(predicate, timeout: float = 120.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.005)
    raise TimeoutError("timed out")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--joint", type=int, default=3)
    parser.add_argument("--steps", type=int, default=8)
    args = parser.parse_args()
    data = load_datasets()
    joint = args.joint
    try:
        design_one(data[joint], TuneSettings(), "fjrtune")
    except ValueError as exc:
        feasible = []
        for j, frf in data.items():
            try:
                design_one(frf, TuneSettings(), "fjrtune")
                feasible.append(j)
            except ValueError:
                pass
        print(f"joint {joint} has no design at the default settings ({str(exc)[:120]}...)")
        if not feasible:
            raise SystemExit("no joint designs at the default settings") from None
        joint = feasible[0]
    print(f"joint {joint}: {data[joint].source}, {len(data[joint].names)} configurations, "
          f"{sum(c.freq_hz.size for c in data[joint].configs)} frequency points")
    app = Dashboard(data, port=free_port(), show_robot=False, joint=joint)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1500, "height": 950})
            page.goto(app.url)
            page.get_by_text("Upload FRF CSV").wait_for(timeout=60_000)
            session = wait(lambda: next(iter(app.sessions.values()), None))
            wait(lambda: session.draws > 0 and not session.worker.busy)
            fid = page.locator("label", has_text="g_m").first.get_attribute("for")
            thumb = page.locator(f"[id='{fid}'] [role=slider]")
            server, browser_s, design_s = [], [], []
            for _ in range(args.steps):
                wait(lambda: page.evaluate(SIGNATURE))
                before_sig = page.evaluate(SIGNATURE)
                before = session.draws
                thumb.focus()
                t0 = time.perf_counter()
                thumb.press("ArrowRight")
                wait(lambda: session.draws > before and not session.worker.busy)
                server.append(session.last_draw_s - t0)
                design_s.append(session.state.outcome.seconds)
                wait(lambda: page.evaluate(SIGNATURE) != before_sig)
                browser_s.append(time.perf_counter() - t0)
            browser.close()
    finally:
        app.stop()

    def line(name: str, xs: list[float]) -> str:
        return f"{name:<36} median {statistics.median(xs):6.3f} s   max {max(xs):6.3f} s   " + " ".join(f"{x:.3f}" for x in xs)

    print(f"{args.steps} slider steps of g_m (0.05 each), fjrtune method, compare off:")
    print(line("design (worker)", design_s))
    print(line("slider -> plots redrawn (server)", server))
    print(line("slider -> plot updated in browser", browser_s))
    print(f"target 0.5 s: {'met' if statistics.median(browser_s) <= 0.5 else 'NOT met'} (median, browser)")


if __name__ == "__main__":
    main()
