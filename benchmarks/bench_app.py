"""Time from a slider move in the browser to updated plots, on a bundled joint.

Starts the dashboard on a free loopback port, opens it in headless Chromium (Debian's package,
via Playwright), moves each spec slider (g_m, phi_m, M_t, alpha, n, tau) a few times to the right with mouse
clicks on the slider's track (each click aims the fewest whole steps that span 2.5 px ahead, as
the track is ~120 px for up to 100 steps; the value only ever rises, so every click is a new
spec), and measures

- server: click -> the tab's plots and table redrawn on the server with the first answer (the
  multi-start's descent from the last design),
- browser: click -> the open-loop Bode plot in the page drawn with that first answer (plotly's
  'plotly_afterplot' event of that plot, timed on the page's clock; ``--polled`` instead polls the
  plots' data from here every 5 ms, the method used before, which loads the page and this process:
  the dashboard's server runs in it),
- search: the whole multi-start (design time), and click -> the last redraw (the best start's
  design, when it is better than the first answer).

Every step is a new spec, so nothing comes from the design cache; every slider starts from the
default settings. The tab designs the joint on its effective plant ("other joints closed", on for
the bundled data), which needs the fjrtune coupled-aware defaults of the other joints (~10 s once
per process): the benchmark waits for them before it times anything, and says so. A step that leaves the controller unchanged (the spec not binding) cannot change
the plot and is timed on the server only. Target: <= 0.3 s for the first answer (issue 8).

The mouse, not the arrow keys: viser's camera also takes the arrow keys pressed on a slider, and
each press then re-renders the 3D view, in software here (about 0.8 s of CPU per press), which a
mouse user never causes. The 3D arm is left out (as ``fjrtune serve --no-robot``) unless
``--robot``: headless Chromium renders it in software too, which takes about two cores of this
machine, not a browser with a GPU.

Run: python benchmarks/bench_app.py [--joint 3] [--steps 6] [--sliders g_m,M_t] [--robot]
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
import re
import socket
import statistics
import time

import numpy as np

from playwright.sync_api import sync_playwright

from fjrtune.app import coupled, effective
from fjrtune.app.dashboard import Dashboard
from fjrtune.app.datasets import load_datasets
from fjrtune.app.design_service import design_one
from fjrtune.app.settings import TuneSettings, default_settings

CHROMIUM = "/usr/lib/chromium/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--disable-quic"]
# Clicks to the right per slider from the default settings, at most (each a new spec).
SLIDER_STEPS = {"g_m": 99, "φ_m": 99, "M_t": 99, "log₁₀ α": 99, "n": 2, "τ": 99}
# Records when each redraw of the open-loop Bode plot happened (plotly's 'plotly_afterplot' event,
# emitted when a Plotly.react has drawn it), on the page's clock (ms since the epoch).
HOOK = """() => {
    window.__fjrLoop = window.__fjrLoop || {times: []};
    for (const gd of document.querySelectorAll('.js-plotly-plot')) {
        if (gd.__fjrHooked || !gd.on) continue;
        gd.__fjrHooked = true;
        gd.on('plotly_afterplot', () => {
            const title = (gd.layout && gd.layout.title && gd.layout.title.text) || '';
            if (title.startsWith('Open loop L')) window.__fjrLoop.times.push(performance.timeOrigin + performance.now());
        });
    }
}"""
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
    parser.add_argument("--steps", type=int, default=6, help="clicks per slider (n has room for 2)")
    parser.add_argument("--robot", action="store_true", help="also draw the 3D Panda (software-rendered in headless Chromium: it takes ~2 cores here)")
    parser.add_argument("--sliders", default=",".join(SLIDER_STEPS), help="comma-separated slider labels")
    parser.add_argument("--polled", action="store_true",
                        help="time the browser by polling the plots' data from here every 5 ms (the method before the page's "
                             "redraw event was used: the polling itself loads the page and this process)")
    args = parser.parse_args()
    sliders = [x.strip() for x in args.sliders.split(",") if x.strip()]
    unknown = [x for x in sliders if x not in SLIDER_STEPS]
    if unknown:
        parser.error(f"unknown slider {', '.join(unknown)}; choose from {', '.join(SLIDER_STEPS)}")
    data = load_datasets()
    joint = args.joint
    t0 = time.perf_counter()
    defaults = coupled.wait_defaults("fjrtune")
    print(f"waited {time.perf_counter() - t0:.1f} s for the fjrtune coupled-aware defaults of the other joints "
          "(the tab designs on the effective plant with them closed) before timing anything")
    matrix = coupled.bundled_matrix()

    def tab_data(j: int):
        """What the tab designs joint j on: its effective FRF with the other joints at the defaults."""
        return effective.effective_data(matrix, j, {k: c for k, c in defaults.items() if k != j})

    def settings(j: int) -> TuneSettings:
        """A new tab's settings of joint j (the robot's spec for a bundled joint)."""
        return replace(default_settings(j, data[j]), closed=True)

    try:
        design_one(tab_data(joint), settings(joint), "fjrtune")
    except ValueError as exc:
        feasible = []
        for j in data:
            try:
                design_one(tab_data(j), settings(j), "fjrtune")
                feasible.append(j)
            except ValueError:
                pass
        print(f"joint {joint} has no design at the default settings ({str(exc)[:120]}...)")
        if not feasible:
            raise SystemExit("no joint designs at the default settings") from None
        joint = feasible[0]
    frf = tab_data(joint)
    print(f"joint {joint}: {frf.source}, {len(frf.names)} configurations, "
          f"{sum(c.freq_hz.size for c in frf.configs)} frequency points")
    app = Dashboard(data, port=free_port(), show_robot=args.robot, joint=joint)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1500, "height": 950})
            page.goto(app.url)
            page.get_by_text("Upload FRF CSV").wait_for(timeout=60_000)
            session = wait(lambda: next(iter(app.sessions.values()), None))
            wait(lambda: session.draws > 0 and not session.worker.busy)
            rows: dict[str, tuple[list[float], list[float], list[float]]] = {}
            unchanged: dict[str, int] = {}
            for label in sliders:
                reset_settings(session)
                fid = page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).first.get_attribute("for")
                track = page.locator(f"[id='{fid}'] .mantine-Slider-track")
                handle = slider_handle(session, label)
                server, browser_s, design_s, final_s = rows.setdefault(label, ([], [], [], []))
                for _ in range(min(SLIDER_STEPS[label], args.steps)):
                    wait(lambda: page.evaluate(SIGNATURE))
                    before_sig = page.evaluate(SIGNATURE)
                    page.evaluate(HOOK)
                    before = session.draws
                    before_c = session.state.outcome.design.controller
                    box = track.bounding_box()
                    # aim whole steps spanning at least 2.5 px ahead, so that the click moves the value
                    px_per_step = box["width"] * handle.step / (handle.max - handle.min)
                    start = float(handle.value)
                    target = start + math.ceil(2.5 / px_per_step) * float(handle.step)
                    x = box["x"] + box["width"] * (target - handle.min) / (handle.max - handle.min)
                    t0, t0_epoch = time.perf_counter(), time.time()
                    page.mouse.click(x, box["y"] + box["height"] / 2)
                    # the first answer: the multi-start's descent from the last design, drawn at once
                    wait(lambda: session.draws > before)
                    first_s = session.last_draw_s - t0
                    first_c = session.state.outcome.design.controller
                    changed = not (np.allclose(first_c.num, before_c.num, rtol=1e-9, atol=0) and np.allclose(first_c.den, before_c.den, rtol=1e-9, atol=0))
                    if changed and args.polled:
                        wait(lambda: page.evaluate(SIGNATURE) != before_sig)
                        browser_s.append(time.perf_counter() - t0)
                    elif changed:
                        # the first redraw after the click (one of the previous step's may still land before it),
                        # looked for by the page itself every 5 ms in its own record: nothing is read from here meanwhile
                        after = "t => window.__fjrLoop.times.find(x => x > t)"
                        page.wait_for_function(after, arg=t0_epoch * 1000.0, polling=5, timeout=120_000)
                        browser_s.append(page.evaluate(after, t0_epoch * 1000.0) / 1000.0 - t0_epoch)
                        wait(lambda: page.evaluate(SIGNATURE) != before_sig)  # untimed: the plot shows new data
                    # then the whole search: the best start drawn when it is better
                    wait(lambda: not session.worker.busy)
                    if not float(handle.value) > start:  # only rightwards: every click a new spec
                        raise SystemExit(f"{label}: the click set {handle.value}, aiming at {target} from {start}")
                    server.append(first_s)
                    design_s.append(session.state.outcome.seconds)
                    final_s.append(session.last_draw_s - t0)
                    if not changed:
                        # the spec is not binding: the same controller, so L's plot does not change
                        unchanged[label] = unchanged.get(label, 0) + 1
            browser.close()
    finally:
        app.stop()

    def line(name: str, xs: list[float]) -> str:
        return f"{name:<10} n={len(xs):<3} median {statistics.median(xs):6.3f} s   90% {quantile(xs, 0.9):6.3f} s   max {max(xs):6.3f} s"

    print(f"fjrtune method, compare off, joint {joint}; seconds from the click:")
    for label, (server, browser_s, design_s, final_s) in rows.items():
        b = f"{statistics.median(browser_s):.3f}" if browser_s else "  -  "
        print(f"{label:<4} first answer: server {statistics.median(server):.3f}  browser {b};  search {statistics.median(design_s):.3f}, "
              f"best drawn {statistics.median(final_s):.3f} (medians)   browser steps: " + " ".join(f"{x:.3f}" for x in browser_s))
    for label, k in unchanged.items():
        print(f"{label}: {k} step(s) left the controller unchanged (spec not binding), timed on the server only")
    every = {k: [x for r in rows.values() for x in r[i]] for i, k in enumerate(("server", "browser", "search", "best drawn"))}
    print("all sliders (first answer: server, browser; the whole multi-start: search, best drawn):")
    for name in ("server", "browser", "search", "best drawn"):
        print("  " + line(name, every[name]))
    met = statistics.median(every["browser"]) <= TARGET_S
    print(f"target {TARGET_S} s (median slider click -> first answer plotted in the browser): {'met' if met else 'NOT met'}")


TARGET_S = 0.3


def quantile(xs: list[float], q: float) -> float:
    return float(np.quantile(np.asarray(xs), q))


def slider_handle(session, label: str):
    """The tab's viser slider handle with this label."""
    return {"g_m": session.gm, "φ_m": session.pm, "M_t": session.mt, "log₁₀ α": session.alpha, "n": session.n, "τ": session.tau}[label]


def reset_settings(session) -> None:
    """Back to the default settings (the tab's controls set from the server) and wait for that design."""
    before = session.draws
    joint = session.state.joint
    defaults = default_settings(joint, session.state.frf)
    session.load_settings(replace(defaults, closed=session.state.settings[joint].closed))
    wait(lambda: session.draws > before and not session.worker.busy)
    time.sleep(0.5)  # let the page settle


if __name__ == "__main__":
    main()
