"""Time from a slider move in the browser to updated plots, on a bundled joint, stage by stage.

Starts the dashboard on a free loopback port, opens it in headless Chromium (Debian's package,
via Playwright), moves each spec slider (g_m, phi_m, M_t, alpha, n, tau) a few times to the right with mouse
clicks on the slider's track (each click aims the fewest whole steps that span 2.5 px ahead, as
the track is ~120 px for up to 100 steps; the value only ever rises, so every click is a new
spec), and measures

- first answer: click -> the open-loop Bode plot in the page drawn with the first answer (the
  multi-start's descent from the last design): plotly's 'plotly_afterplot' event of that plot,
  timed on the page's clock (``--polled`` instead polls the plots' data from here every 5 ms, the
  method used before, which loads the page and this process: the dashboard's server runs in it),
- its stages (the breakdown): the slider's message reaching the server's callback; the design
  (the solver's descent from the last design); its analysis (the solver's ``_finish``: the drive's
  C(z), its analysis on the data, the spec checks; 0 when the page is updated with the design
  before it, the solver's ``DesignPreview``, and ``_finish``'s time is given after); the figures, table and status built (the
  worker's ``render_design``); the wait for viser's event loop; the figures' JSON
  (``Figure.to_json``) and the rest of the page update on that loop; the wait until the update
  leaves the server on the websocket (viser sends in windows of 1/60 s) and its bytes (the JSON
  strings, and the frame on the wire: viser's zstd-compressed msgpack); its way to the page's main
  thread (viser decodes the frame in a web worker); the page until plotly starts drawing (React,
  JSON.parse) and plotly's drawing of the Bode plot (Plotly.react -> 'plotly_afterplot'),
- the click's own part split at the page's input event (its ``pointerdown``'s time stamp):
  Playwright's dispatch before it, the page's slider (Mantine moves it on the next animation
  frame) and viser's sender after it; and what the afterplot leaves out, the frame with the new
  plot painted (a task posted from the next animation frame runs once that frame is painted).
  "First answer on screen", the page's input event -> that frame painted, is what a user's
  click waits for (the interaction-to-next-paint of the web's metrics),
- search: the whole multi-start (design time), and click -> the last redraw (the best start's
  design, when it is better than the first answer),
- the CPU each part used from the click to the search's end (this process with the dashboard's
  server, the solver's worker processes, the browser's processes; from /proc): the time a step
  takes on the two cores, which its wall times show only mixed with whatever else runs.

The stages are timed by wrapping, in this process only, the functions named above (the solver's
``_finish``, the app's ``render_design``, ``Figure.to_json``, the session's update and the
websocket's ``send``) and, in the page, viser's web-worker messages, ``JSON.parse`` and
``Plotly.react``; server and page clocks are both the machine's wall clock.

Every step is a new spec, so nothing comes from the design cache; every slider starts from the
default settings; every click waits for the dashboard to settle (the search and the whole-arm
check of its result done), as a user reads the result before the next move. The tab designs the joint on its effective plant ("other joints closed", on for
the bundled data), which needs the fjrtune coupled-aware defaults of the other joints (~10 s once
per process): the benchmark waits for them before it times anything, and says so. A step that
leaves the controller unchanged (the spec not binding) cannot change the plot and is timed on the
server only. Targets (issue 22): first answer plotted median <= 0.15 s and 90 % <= 0.25 s; the best
design drawn median <= 1.0 s.

The mouse, not the arrow keys: viser's camera also takes the arrow keys pressed on a slider, and
each press then re-renders the 3D view, in software here (about 0.8 s of CPU per press), which a
mouse user never causes. The 3D arm is left out (as ``fjrtune serve --no-robot``) unless
``--robot``: headless Chromium renders it in software too, which takes about two cores of this
machine, not a browser with a GPU. The machine's load (``os.getloadavg``) is printed before and
after: the figures mean little on a loaded machine.

Run: python benchmarks/bench_app.py [--joint 3] [--steps 6] [--sliders g_m,M_t] [--robot]
"""

from __future__ import annotations

import argparse
import math
import os
import re
import socket
import statistics
import threading
import time
from dataclasses import replace

import numpy as np
import websockets.asyncio.server
from playwright.sync_api import sync_playwright

import fjrtune.solver.design as solver_design
from fjrtune.app import coupled, effective, gui_design, plots
from fjrtune.app.dashboard import ClientSession, Dashboard
from fjrtune.app.datasets import load_datasets
from fjrtune.app.design_service import design_one
from fjrtune.app.settings import TuneSettings, default_settings

CHROMIUM = "/usr/lib/chromium/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--disable-quic"]
# Clicks to the right per slider from the default settings, at most (each a new spec).
SLIDER_STEPS = {"g_m": 99, "φ_m": 99, "M_t": 99, "log₁₀ α": 99, "n": 2, "τ": 99}
TARGET_MEDIAN_S, TARGET_P90_S, TARGET_BEST_S = 0.15, 0.25, 1.0
# In the page, from its start: viser's message batches as they reach the main thread from its
# websocket worker (with the length of the plotly JSON they carry), JSON.parse of large strings
# and every Plotly.react, on the page's clock (ms since the epoch).
PAGE_PROBE = """(() => {
    const now = () => performance.timeOrigin + performance.now();
    const probe = window.__fjr = {downs: [], sends: [], batches: [], parses: [], reacts: [], afterplots: [], paints: []};
    // the click as the page gets it: the input event's own time stamp
    window.addEventListener('pointerdown', ev => probe.downs.push(performance.timeOrigin + ev.timeStamp), true);
    const desc = Object.getOwnPropertyDescriptor(Worker.prototype, 'onmessage');
    Object.defineProperty(Worker.prototype, 'onmessage', {
        configurable: true, get() { return desc.get.call(this); },
        set(fn) {
            desc.set.call(this, fn && function (ev) {
                const d = ev.data;
                if (d && d.type === 'message_batch') {
                    let plotly = 0;
                    for (const m of d.messages) {
                        const s = m.updates && m.updates._plotly_json_str;
                        if (typeof s === 'string') plotly += s.length;
                    }
                    probe.batches.push({t: now(), n: d.messages.length, plotly});
                }
                return fn.call(this, ev);
            });
        },
    });
    // the page's control messages as they go to viser's websocket worker
    const post = Worker.prototype.postMessage;
    Worker.prototype.postMessage = function (data, ...rest) {
        if (data && data.type === 'send' && data.message && data.message.type === 'GuiUpdateMessage') probe.sends.push(now());
        return post.call(this, data, ...rest);
    };
    const parse = JSON.parse;
    JSON.parse = function (text, reviver) {
        if (typeof text !== 'string' || text.length < 20000) return parse.call(this, text, reviver);
        const t0 = now();
        const out = parse.call(this, text, reviver);
        probe.parses.push({t0, t1: now(), n: text.length});
        return out;
    };
})()"""
# Each step: wrap Plotly.react (once plotly.js is there) and hook every plot's 'plotly_afterplot'.
HOOK = """() => {
    const probe = window.__fjr, now = () => performance.timeOrigin + performance.now();
    const title = gd => (gd.layout && gd.layout.title && gd.layout.title.text) || '';
    if (window.Plotly && !window.Plotly.__fjrWrapped) {
        const react = window.Plotly.react;
        window.Plotly.react = function (gd, data, layout, config) {
            const t0 = now();
            const out = react.apply(this, arguments);
            probe.reacts.push({t0, t1: now(), title: (layout && layout.title && layout.title.text) || ''});
            return out;
        };
        window.Plotly.__fjrWrapped = true;
    }
    for (const gd of document.querySelectorAll('.js-plotly-plot')) {
        if (gd.__fjrHooked || !gd.on) continue;
        gd.__fjrHooked = true;
        gd.on('plotly_afterplot', () => {
            const t = now();
            probe.afterplots.push({t, title: title(gd)});
            // the frame with the new plot: a task posted from the next animation frame runs after it is painted
            requestAnimationFrame(() => {
                const channel = new MessageChannel();
                channel.port1.onmessage = () => probe.paints.push({after: t, t: now()});
                channel.port2.postMessage(0);
            });
        });
    }
}"""
SIGNATURE = """() => Array.from(document.querySelectorAll('.js-plotly-plot')).filter(gd => gd.offsetParent !== null)
    .map(gd => (gd._fullData || []).reduce((acc, tr) => acc + Array.from(tr.y || []).reduce((a, v) => a + (Number.isFinite(v) ? Math.abs(v) : 0), 0), 0))"""
LOOP_TITLE = "Open loop L"
VISITED_TABS = ("Bode C", "S T U", "Steps", "Nyquist", "Coupled", "Margins")
# perf_counter -> the wall clock (the page's clock), taken once
EPOCH_OFFSET = time.time() - time.perf_counter()


class ServerProbe:
    """Time stamps of the server's stages, by wrapping (in this process only) the functions that
    do them; every record is (perf_counter start, end, extra)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.records: dict[str, list[tuple[float, float, object]]] = {}

    def add(self, kind: str, t0: float, t1: float, extra: object = None) -> None:
        with self.lock:
            self.records.setdefault(kind, []).append((t0, t1, extra))

    def wrap(self, owner: object, name: str, kind: str, extra=None) -> None:
        fn = getattr(owner, name)
        probe = self

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            probe.add(kind, t0, time.perf_counter(), None if extra is None else extra(args, out))
            return out

        setattr(owner, name, timed)

    def install(self) -> None:
        self.wrap(solver_design, "_finish", "analysis")
        if hasattr(solver_design, "DesignPreview"):
            self.wrap(solver_design.DesignPreview, "__init__", "preview")
        self.wrap(gui_design, "render_design", "figures")
        self.wrap(plots.Figure, "to_json", "json", lambda args, out: len(out))
        self.wrap(ClientSession, "request_design", "request")
        self.wrap(ClientSession, "_control_message", "message")
        self.wrap(ClientSession, "_design_done", "update", lambda args, out: args[3])  # final
        if hasattr(ClientSession, "_preview_done"):
            self.wrap(ClientSession, "_preview_done", "update", lambda args, out: False)
        send = websockets.asyncio.server.ServerConnection.send
        probe = self

        async def timed_send(conn, message, *args, **kwargs):
            t = time.perf_counter()
            probe.add("send", t, t, len(message) if isinstance(message, (bytes, bytearray, memoryview, str)) else None)
            return await send(conn, message, *args, **kwargs)

        websockets.asyncio.server.ServerConnection.send = timed_send

    def after(self, kind: str, t: float, until: float = math.inf) -> list[tuple[float, float, object]]:
        with self.lock:
            return [r for r in self.records.get(kind, []) if t <= r[0] < until]

    def first(self, kind: str, t: float) -> tuple[float, float, object] | None:
        found = self.after(kind, t)
        return found[0] if found else None


def drawn(session: ClientSession):
    """The outcome on the session's page (a search's preview too), or the tab's kept one for a
    dashboard that draws kept designs only."""
    return getattr(session, "drawn", None) or session.state.outcome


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


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


def cpu_by_group() -> dict[str, float]:
    """CPU seconds (user + system, all threads) so far of this process (the dashboard's server and
    this benchmark), of its solver worker processes (python descendants) and of the browser (the
    Chromium descendants), read from /proc: unlike the stages' wall times, what a step costs on
    the two cores whatever else the machine runs (other descendants, e.g. Playwright's driver, are
    'other')."""
    tick = os.sysconf("SC_CLK_TCK")
    procs: dict[int, tuple[int, str, float]] = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as f:
                stat = f.read()
        except OSError:  # gone meanwhile
            continue
        close = stat.rfind(")")
        fields = stat[close + 2:].split()
        procs[int(name)] = (int(fields[1]), stat[stat.find("(") + 1:close], (int(fields[11]) + int(fields[12])) / tick)
    me = os.getpid()
    out = {"server": procs.get(me, (0, "", 0.0))[2], "workers": 0.0, "browser": 0.0, "other": 0.0}
    for pid, (ppid, comm, cpu) in procs.items():
        while ppid not in (0, 1, me) and ppid in procs:
            ppid = procs[ppid][0]
        if pid == me or ppid != me:
            continue
        group = "browser" if comm.startswith("chrom") else "workers" if comm.startswith("python") else "other"
        out[group] += cpu
    return out


# The breakdown's rows: (key, label); seconds, kB for a key ending in _kb, a count for _n.
STAGES = (
    ("to_server", "slider click -> server callback"),
    ("click_page", "  click -> page sends the value"),
    ("click_event", "    click -> the page's input event (Playwright)"),
    ("event_send", "    input event -> page sends the value"),
    ("page_server", "  page -> server's event loop"),
    ("loop_callback", "  event loop -> viser's callback thread"),
    ("design", "design: descent from the last design (solver)"),
    ("analysis", "analysis: drive's C(z), checks (solver _finish)"),
    ("drive_after", "  (made after the plot's update instead)"),
    ("figures", "figures, table, status built (render_design)"),
    ("loop_wait", "wait for viser's event loop"),
    ("json", "figures' JSON (Figure.to_json)"),
    ("update_rest", "rest of the page update (viser, table, steps)"),
    ("to_socket", "update -> websocket send (viser's window)"),
    ("server", "= server: click -> update sent"),
    ("to_page", "websocket -> page's main thread (decode)"),
    ("page_pre", "page: until Plotly.react (React, JSON.parse)"),
    ("parse", "  of which JSON.parse (all plots)"),
    ("plotly", "plotly: Plotly.react -> afterplot (Bode L)"),
    ("drawn", "server sent -> Bode L drawn"),
    ("reacts_n", "Plotly.react calls for the update (count)"),
    ("reacts", "  their time, in all (a hidden plot's: ~0)"),
    ("first", "= first answer drawn: click -> afterplot"),
    ("painted", "  afterplot -> that frame painted"),
    ("event_painted", "  the page's input event -> frame painted"),
    ("best", "best design drawn: click -> last redraw"),
    ("cpu_server", "CPU, click -> search done: server process"),
    ("cpu_workers", "  the solver's worker processes"),
    ("cpu_browser", "  the browser (Chromium's processes)"),
    ("json_kb", "JSON of the update (kB)"),
    ("wire_kb", "websocket frame on the wire (kB)"),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--joint", type=int, default=3)
    parser.add_argument("--steps", type=int, default=6, help="clicks per slider (n has room for 2)")
    parser.add_argument("--robot", action="store_true", help="also draw the 3D Panda (software-rendered in headless Chromium: it takes ~2 cores here)")
    parser.add_argument("--sliders", default=",".join(SLIDER_STEPS), help="comma-separated slider labels")
    parser.add_argument("--visit-tabs", action="store_true",
                        help="open every tab once before timing (then Bode L again), as a user who has looked around: "
                             "viser keeps a visited tab's plots mounted, hidden, and redraws them on every update")
    parser.add_argument("--polled", action="store_true",
                        help="time the browser by polling the plots' data from here every 5 ms (the method before the page's "
                             "redraw event was used: the polling itself loads the page and this process)")
    args = parser.parse_args()
    sliders = [x.strip() for x in args.sliders.split(",") if x.strip()]
    unknown = [x for x in sliders if x not in SLIDER_STEPS]
    if unknown:
        parser.error(f"unknown slider {', '.join(unknown)}; choose from {', '.join(SLIDER_STEPS)}")
    print(f"before: {load()}")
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
    probe = ServerProbe()
    probe.install()
    app = Dashboard(data, port=free_port(), show_robot=args.robot, joint=joint)
    rows: dict[str, dict[str, list[float]]] = {}
    unchanged: dict[str, int] = {}
    checks_waited: list[float] = []  # per step that found the whole-arm check running: the wait for it
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1500, "height": 950})
            page.add_init_script(PAGE_PROBE)
            page.goto(app.url)
            page.get_by_text("Upload FRF CSV").wait_for(timeout=60_000)
            session = wait(lambda: next(iter(app.sessions.values()), None))
            wait(lambda: session.draws > 0 and not session.worker.busy)
            wait(session.layout_settled.is_set)
            if args.visit_tabs:
                for tab in (*VISITED_TABS, "Bode L"):
                    page.get_by_role("tab", name=tab).click()
                    page.wait_for_function("() => Array.from(document.querySelectorAll('.js-plotly-plot'))"
                                           ".some(gd => gd.offsetParent !== null && gd._fullLayout)", timeout=30_000)
            for label in sliders:
                reset_settings(session)
                fid = page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).first.get_attribute("for")
                track = page.locator(f"[id='{fid}'] .mantine-Slider-track")
                handle = slider_handle(session, label)
                row = rows.setdefault(label, {})
                for _ in range(min(SLIDER_STEPS[label], args.steps)):
                    wait(lambda: page.evaluate(SIGNATURE))
                    # the step starts from a settled dashboard, as a user's does (who reads the result
                    # first): the whole-arm check of the last design (about 0.15 s, after its search)
                    # done, not cancelled by the click and competing with the first answer
                    t_check = time.perf_counter()
                    if session.coupled_worker.busy:
                        checks_waited.append(0.0)
                        wait(lambda: not session.coupled_worker.busy)
                        checks_waited[-1] = time.perf_counter() - t_check
                    before_sig = page.evaluate(SIGNATURE)
                    page.evaluate(HOOK)
                    before = session.draws
                    before_c = drawn(session).design.controller
                    box = track.bounding_box()
                    # aim whole steps spanning at least 2.5 px ahead, so that the click moves the value
                    px_per_step = box["width"] * handle.step / (handle.max - handle.min)
                    start = float(handle.value)
                    target = start + math.ceil(2.5 / px_per_step) * float(handle.step)
                    x = box["x"] + box["width"] * (target - handle.min) / (handle.max - handle.min)
                    cpu0 = cpu_by_group()
                    t0 = time.perf_counter()
                    t0_epoch = t0 + EPOCH_OFFSET
                    page.mouse.click(x, box["y"] + box["height"] / 2)
                    # the first answer: the multi-start's descent from the last design, drawn at once
                    wait(lambda: session.draws > before)
                    first_c = drawn(session).design.controller
                    changed = not (np.allclose(first_c.num, before_c.num, rtol=1e-9, atol=0) and np.allclose(first_c.den, before_c.den, rtol=1e-9, atol=0))
                    browser_s = painted_ms = None
                    if changed and args.polled:
                        wait(lambda: page.evaluate(SIGNATURE) != before_sig)
                        browser_s = time.perf_counter() - t0
                    elif changed:
                        # the first redraw after the click (one of the previous step's may still land before it),
                        # looked for by the page itself every 5 ms in its own record: nothing is read from here meanwhile
                        after = f"t => window.__fjr.afterplots.find(x => x.t > t && x.title.startsWith('{LOOP_TITLE}'))"
                        page.wait_for_function(after, arg=t0_epoch * 1000.0, polling=5, timeout=120_000)
                        drawn_ms = page.evaluate(after, t0_epoch * 1000.0)["t"]
                        browser_s = drawn_ms / 1000.0 - t0_epoch
                        paint = "t => window.__fjr.paints.find(x => x.after === t) ?? null"
                        page.wait_for_function(paint, arg=drawn_ms, polling=5, timeout=120_000)
                        painted_ms = page.evaluate(paint, drawn_ms)["t"]
                        wait(lambda: page.evaluate(SIGNATURE) != before_sig)  # untimed: the plot shows new data
                    # then the whole search: the best start drawn when it is better
                    wait(lambda: not session.worker.busy)
                    cpu1 = cpu_by_group()
                    if not float(handle.value) > start:  # only rightwards: every click a new spec
                        raise SystemExit(f"{label}: the click set {handle.value}, aiming at {target} from {start}")
                    stages = step_stages(probe, page, t0, browser_s if not args.polled else None)
                    stages["search"] = session.state.outcome.seconds
                    stages["best"] = session.last_draw_s - t0
                    for group in cpu1:
                        stages[f"cpu_{group}"] = cpu1[group] - cpu0[group]
                    if browser_s is not None:
                        stages["first"] = browser_s
                    if painted_ms is not None:
                        stages["painted"] = (painted_ms - drawn_ms) / 1000.0
                        if stages.get("click_event") is not None:  # the page's input event, from step_stages
                            stages["event_painted"] = painted_ms / 1000.0 - t0_epoch - stages["click_event"]
                    for k, v in stages.items():
                        if v is not None:
                            row.setdefault(k, []).append(v)
                    if not changed:
                        # the spec is not binding: the same controller, so L's plot does not change
                        unchanged[label] = unchanged.get(label, 0) + 1
            browser.close()
    finally:
        app.stop()
    print_report(rows, unchanged, joint, args.robot)
    steps = len([x for r in rows.values() for x in r.get("server", [])])
    if checks_waited:
        print(f"the last design's whole-arm check was still running when {len(checks_waited)} of {steps} steps were due; "
              f"they waited for it (median {statistics.median(checks_waited):.3f} s)")
    print(f"after: {load()}")


def step_stages(probe: ServerProbe, page, t0: float, browser_s: float | None) -> dict[str, float | None]:
    """The first answer's stages of the step clicked at ``t0`` (perf_counter), in seconds (kB for
    the sizes); None where a stage was not seen (the page's when the plot did not change)."""
    out: dict[str, float | None] = {}
    request = probe.first("request", t0)
    update = probe.first("update", t0)  # the first answer's page update (ClientSession._design_done)
    if request is None or update is None:
        return out
    finish = [r for r in probe.after("analysis", request[0], update[0])]
    previews = probe.after("preview", request[0], update[0])  # the update drew the design before its drive's part
    figures = [r for r in probe.after("figures", request[0], update[0])]
    out["to_server"] = request[0] - t0
    message = probe.first("message", t0)
    page_sent = page.evaluate("t => window.__fjr.sends.find(x => x >= t) ?? null", (t0 + EPOCH_OFFSET) * 1000.0)
    if message is not None and page_sent is not None and message[0] <= request[0]:
        out["click_page"] = page_sent / 1000.0 - EPOCH_OFFSET - t0
        down = page.evaluate("t => window.__fjr.downs.find(x => x >= t) ?? null", (t0 + EPOCH_OFFSET) * 1000.0)
        if down is not None and down <= page_sent:
            out["click_event"] = down / 1000.0 - EPOCH_OFFSET - t0
            out["event_send"] = (page_sent - down) / 1000.0
        out["page_server"] = message[0] - (page_sent / 1000.0 - EPOCH_OFFSET)
        out["loop_callback"] = request[0] - message[0]
    if previews:
        out["design"] = previews[-1][0] - request[0]
        out["analysis"] = 0.0
        drive = probe.first("analysis", update[0])
        if drive is not None:
            out["drive_after"] = drive[1] - drive[0]
    elif finish:
        out["design"] = finish[-1][0] - request[0]
        out["analysis"] = finish[-1][1] - finish[-1][0]
    if figures:
        out["figures"] = figures[-1][1] - figures[-1][0]
        out["loop_wait"] = update[0] - figures[-1][1]
    json_calls = probe.after("json", update[0], update[1])
    out["json"] = sum(r[1] - r[0] for r in json_calls)
    out["update_rest"] = (update[1] - update[0]) - out["json"]
    out["json_kb"] = sum(r[2] for r in json_calls) / 1e3
    sent = probe.first("send", update[1])
    if sent is None:
        return out
    out["to_socket"] = sent[0] - update[1]
    out["server"] = sent[0] - t0
    out["wire_kb"] = (sent[2] or 0) / 1e3
    if browser_s is None:
        return out
    sent_ms = (sent[0] + EPOCH_OFFSET) * 1000.0
    page_side = page.evaluate("""([t, title]) => {
        const p = window.__fjr;
        const batch = p.batches.find(b => b.t >= t - 5 && b.plotly > 0);
        const react = p.reacts.find(r => r.t0 >= t && r.title.startsWith(title));
        const drawn = p.afterplots.find(a => a.t >= t && a.title.startsWith(title));
        const parse = p.parses.filter(x => x.t0 >= t && (!drawn || x.t0 <= drawn.t)).reduce((a, x) => a + x.t1 - x.t0, 0);
        // every plot redrawn for this update's batch (hidden ones of visited tabs too), before the next batch came
        const next = batch ? p.batches.find(b => b.t > batch.t) : null;
        const batchReacts = batch ? p.reacts.filter(r => r.t0 >= batch.t && (!next || r.t0 < next.t)) : [];
        const reactsMs = batchReacts.reduce((a, r) => a + r.t1 - r.t0, 0);
        return {batch: batch ? batch.t : null, react: react ? react.t0 : null, drawn: drawn ? drawn.t : null, parse,
                reacts: batchReacts.length, reactsMs};
    }""", [sent_ms, LOOP_TITLE])
    if page_side["batch"] is not None and page_side["react"] is not None and page_side["drawn"] is not None:
        out["to_page"] = (page_side["batch"] - sent_ms) / 1e3
        out["page_pre"] = (page_side["react"] - page_side["batch"]) / 1e3
        out["parse"] = page_side["parse"] / 1e3
        out["plotly"] = (page_side["drawn"] - page_side["react"]) / 1e3
        out["drawn"] = (page_side["drawn"] - sent_ms) / 1e3
        out["reacts_n"] = page_side["reacts"]
        out["reacts"] = page_side["reactsMs"] / 1e3
    return out


def print_report(rows: dict[str, dict[str, list[float]]], unchanged: dict[str, int], joint: int, robot: bool) -> None:
    def values(key: str) -> list[float]:
        return [x for r in rows.values() for x in r.get(key, [])]

    view = "3D robot view on" if robot else "robot view off"
    print(f"fjrtune method, compare off, joint {joint}, {view}; first answer drawn per slider (medians, s):")
    for label, r in rows.items():
        first = r.get("first", [])
        f = f"{statistics.median(first):.3f}" if first else "  -  "
        print(f"  {label:<8} first answer: server {statistics.median(r['server']):.3f}  drawn {f};  "
              f"search {statistics.median(r['search']):.3f}, best drawn {statistics.median(r['best']):.3f}"
              "   drawn steps: " + " ".join(f"{x:.3f}" for x in first))
    for label, k in unchanged.items():
        print(f"  {label}: {k} step(s) left the controller unchanged (spec not binding), timed on the server only")
    print("per-step breakdown of the first answer (all sliders):")
    for key, label in STAGES:
        xs = values(key)
        if not xs:
            continue
        unit = "kB" if key.endswith("_kb") else "  " if key.endswith("_n") else "s "
        fmt = "{:7.1f}" if key.endswith(("_kb", "_n")) else "{:7.3f}"
        print(f"  {label:<48} n={len(xs):<3} median {fmt.format(statistics.median(xs))} {unit}  90% {fmt.format(quantile(xs, 0.9))} {unit}")
    server, design = values("server"), values("design")
    if server and design and len(server) == len(design):
        share = statistics.median([d / s for d, s in zip(design, server)])
        print(f"  the design's share of the server time (median of design / server per step): {share:.0%}")
    search = values("search")
    print(f"  whole multi-start (search)                      n={len(search):<3} median {statistics.median(search):7.3f} s   "
          f"90% {quantile(search, 0.9):7.3f} s")
    first, best = values("first"), values("best")
    if first:
        ok = statistics.median(first) <= TARGET_MEDIAN_S and quantile(first, 0.9) <= TARGET_P90_S
        print(f"first answer drawn: median {statistics.median(first):.3f} s, 90% {quantile(first, 0.9):.3f} s "
              f"(target median <= {TARGET_MEDIAN_S} s, 90% <= {TARGET_P90_S} s): {'met' if ok else 'NOT met'}")
    screen = values("event_painted")
    if screen:
        ok = statistics.median(screen) <= TARGET_MEDIAN_S and quantile(screen, 0.9) <= TARGET_P90_S
        print(f"first answer on screen (the page's input event -> that frame painted): median {statistics.median(screen):.3f} s, "
              f"90% {quantile(screen, 0.9):.3f} s (same target): {'met' if ok else 'NOT met'}")
    print(f"best design drawn: median {statistics.median(best):.3f} s, 90% {quantile(best, 0.9):.3f} s "
          f"(target median <= {TARGET_BEST_S} s): {'met' if statistics.median(best) <= TARGET_BEST_S else 'NOT met'}")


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
