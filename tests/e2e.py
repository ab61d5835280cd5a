"""The browser tests' helpers, in one place: the dashboard server and the Chromium tab they
drive, and reading and operating the page as a user does (the fixtures are in conftest.py).

Tests wait for the element or the server state they check (Playwright's ``expect`` and
``wait_for_function``, :func:`wait_until` on the server's state), never for a fixed time, and
move sliders with mouse clicks on the track: viser's camera also takes arrow keys pressed on a
slider, and each press then re-renders the 3D view.
"""

from __future__ import annotations

import io
import re
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from fjrtune.app.dashboard import Dashboard
from fjrtune.app.datasets import load_datasets
from fjrtune.solver.frf import FRFData

CHROMIUM = "/usr/lib/chromium/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run", "--disable-quic",
]
VIEWPORT = {"width": 1500, "height": 950}

needs_chromium = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="needs Debian's chromium package")

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout: float, what: str):
    """Poll the server's state until ``predicate()`` is truthy; returns its value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def feasible_joint(data) -> int:
    """The first joint whose design at the default settings is feasible (designed into the cache
    here, so the tab's first design comes from it). A new tab designs the bundled joints on their
    effective plant (other joints closed at the fjrtune defaults): that is the data designed here."""
    from fjrtune.app import coupled, effective
    from fjrtune.app.design_service import design_one
    from fjrtune.app.settings import TuneSettings

    defaults = coupled.wait_defaults("fjrtune")
    for joint in data:
        frf = effective.effective_data(coupled.bundled_matrix(), joint, {k: c for k, c in defaults.items() if k != joint})
        try:
            design_one(frf, TuneSettings(closed=True), "fjrtune")
        except ValueError:
            continue
        return joint
    pytest.skip("no joint of the data designs at the default settings")


def make_app(show_robot: bool) -> Dashboard:
    data = load_datasets()
    return Dashboard(data, host="127.0.0.1", port=free_port(), show_robot=show_robot, joint=feasible_joint(data))


def page_errors(pg) -> list[str]:
    """The page's uncaught script errors so far (plotly.js's among them: its
    "_redrawFromAutoMarginCount" error came from a plot moved into a docked panel after it was
    drawn, issue 20 item 8)."""
    return list(pg.errors)


def open_tab(app: Dashboard, browser, viewport=VIEWPORT):
    """A new browser tab on ``app`` after its first design; ``tab.session`` is its server session."""
    context = browser.new_context(viewport=viewport, accept_downloads=True)
    # Playwright's own waits (a click until the element takes it, a screenshot until the page
    # renders) get the time a loaded 2-core machine needs with the 3D arm drawn in software: at
    # its default 30 s a screenshot and a click of the robot tab timed out there under load
    context.set_default_timeout(90_000)
    pg = context.new_page()
    pg.errors = []  # the page's uncaught script errors (plotly's among them)
    pg.on("pageerror", lambda exc: pg.errors.append(str(exc)))
    known = set(app.sessions)
    pg.goto(app.url)
    pg.get_by_text("Upload FRF CSV").wait_for(timeout=60_000)
    session = wait_until(lambda: next((s for c, s in app.sessions.items() if c not in known), None), 30, "the tab's session")
    # the search's final design, not its first answer: a later, better one replaces that on screen
    wait_until(lambda: session.draws > 0 and not session.worker.busy, 120, "the first design")
    # without the 3D arm the plots widen once the page has laid itself out: clicks aimed before
    # that would land elsewhere
    wait_until(session.layout_settled.is_set, 60, "the page's final layout")
    pg.session = session
    return pg


# --- reading and operating the page ---------------------------------------------------------


def table_text(pg) -> str:
    pg.get_by_role("tab", name="Margins").click()
    return pg.locator("#fjrtune-margins").inner_text()


# The traces of the plotly figures shown in the active tab: name, x and y as the browser plots them.
SHOWN_TRACES = """() => Array.from(document.querySelectorAll('.js-plotly-plot')).filter(gd => gd.offsetParent !== null).map(gd =>
    (gd._fullData || []).map(t => ({name: t.name ?? '', x: Array.from(t.x || [], Number), y: Array.from(t.y || [], Number)})))"""


def shown_traces(pg, tab: str, first_name: str | None = None) -> list[dict]:
    """The traces of the (one) figure on plot tab ``tab``, once it has data (and, if given, once
    one of its traces is named ``first_name``)."""
    pg.get_by_role("tab", name=tab).click()
    pg.wait_for_function(
        """([name]) => Array.from(document.querySelectorAll('.js-plotly-plot')).some(gd => gd.offsetParent !== null
            && (gd._fullData || []).some(t => t.y && t.y.length > 0 && (name === null || t.name === name)))""",
        arg=[first_name], timeout=30_000,
    )
    (traces,) = pg.evaluate(SHOWN_TRACES)
    return traces


def wait_first_trace(pg, tab: str, y: list[float], same: bool) -> None:
    """Wait until the first trace on plot tab ``tab`` shows ``y`` (``same``) or something else."""
    pg.get_by_role("tab", name=tab).click()
    pg.wait_for_function(
        """([y, same]) => Array.from(document.querySelectorAll('.js-plotly-plot')).some(gd => {
            const t = gd.offsetParent !== null && gd._fullData && gd._fullData[0];
            if (!t || !t.y) return false;
            const shown = Array.from(t.y, Number);
            const equal = shown.length === y.length && shown.every((v, i) => Math.abs(v - y[i]) <= 1e-9 * Math.max(1, Math.abs(y[i])));
            return equal === same;
        })""",
        arg=[y, same], timeout=30_000,
    )


def js_number(x: float) -> str:
    """``x`` as JavaScript prints it (``aria-valuenow``): shortest round trip, no trailing ``.0``."""
    text = repr(float(x))
    return text[:-2] if text.endswith(".0") else text


def slider(pg, label: str):
    """(thumb, track) of the slider labelled exactly ``label``."""
    fid = pg.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).first.get_attribute("for")
    root = pg.locator(f"[id='{fid}']")
    return root.locator("[role=slider]"), root.locator(".mantine-Slider-track")


def settled_box(locator) -> dict:
    """``locator``'s bounding box once it has kept its place for an animation frame (a panel
    scrolled into view scrolls smoothly; a layout change moves it)."""
    locator.evaluate("""el => new Promise(done => {
        let last = null;
        const step = () => {
            const b = el.getBoundingClientRect(), key = [b.x, b.y, b.width, b.height].join();
            if (key === last) done(); else { last = key; requestAnimationFrame(step); }
        };
        step();
    })""")
    return locator.bounding_box()


def slider_aim(pg, label: str):
    """A function value -> (x, y) of the point on the slider's track that sets ``value``, for
    clicks in quick succession (the slider scrolled into view and settled first)."""
    thumb, track = slider(pg, label)
    lo, hi = float(thumb.get_attribute("aria-valuemin")), float(thumb.get_attribute("aria-valuemax"))
    track.scroll_into_view_if_needed()
    box = settled_box(track)
    return lambda value: (box["x"] + box["width"] * (value - lo) / (hi - lo), box["y"] + box["height"] / 2)


def click_slider(pg, label: str, value: float) -> None:
    """Click the slider's track where ``value`` is, as a mouse user moves it: Playwright's click
    on the track, which scrolls it into view, waits until it stands still and checks that the
    click reaches it."""
    thumb, track = slider(pg, label)
    lo, hi = float(thumb.get_attribute("aria-valuemin")), float(thumb.get_attribute("aria-valuemax"))
    box = track.bounding_box()
    track.click(position={"x": box["width"] * (value - lo) / (hi - lo), "y": box["height"] / 2}, force=False)


def page_value(pg, label: str) -> float:
    return float(slider(pg, label)[0].get_attribute("aria-valuenow"))


def notification(pg, text: str):
    loc = pg.get_by_text(text).first
    loc.wait_for(timeout=30_000)
    return loc


def small_upload(joint: int, n_freq: int = 80) -> FRFData:
    """Two configurations of the solver's generated benchmark joint, tagged for ``joint``."""
    from fjrtune.solver.plants import benchmark_family

    _, frf = benchmark_family(n_freq=n_freq)
    return FRFData(frf.configs[1:3], {"joint": str(joint), "units": "rad/Nm"}, None)


def db(x) -> np.ndarray:
    return 20 * np.log10(np.abs(x))


def colourful(png: bytes, box: dict | None = None) -> float:
    """Fraction of the pixels in ``box`` (CSS px of the page) that are clearly coloured (plot lines,
    the drums), not white, grey or black."""
    from PIL import Image

    image = Image.open(io.BytesIO(png)).convert("RGB")
    if box is not None:
        image = image.crop((int(box["x"]), int(box["y"]), int(box["x"] + box["width"]), int(box["y"] + box["height"])))
    rgb = np.asarray(image, dtype=int)
    return float(np.mean(rgb.max(axis=2) - rgb.min(axis=2) > 60))


def dismiss_webgl_notice(pg) -> None:
    """Close viser's notice about software WebGL (headless Chromium has no GPU): it would cover the
    view. Its close button gets the click as a DOM event: a page that renders the 3D arm in
    software under load can take longer than Playwright's click allows to answer input events."""
    notice = pg.get_by_text("Software WebGL rendering detected")
    if notice.count():
        notice.locator("xpath=ancestor::div[contains(@class, 'Notification-root')][1]").locator("button").first.dispatch_event("click")
        notice.wait_for(state="detached", timeout=60_000)


def upload(pg, name: str, content: bytes, mime: str = "text/csv") -> None:
    """Upload ``content`` as file ``name`` through the Data folder's upload button (which takes
    FRF CSVs, saved tuning files and gains files; viser names its file input after the button)."""
    field = pg.locator(f"[id='file_upload_{pg.session.upload_btn._impl.uuid}']")
    field.set_input_files(files=[{"name": name, "mimeType": mime, "buffer": content}])


def clear_notifications(pg) -> None:
    """Close every notification with its close button, as a user would: the software-WebGL warning
    and viser's upload notices stay until closed, and they sit over the plots' top left."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeoutError
    from playwright.sync_api import expect

    roots = pg.locator(".mantine-Notification-root")
    for _ in range(20):
        if roots.count() == 0:
            return
        try:
            roots.first.locator("button").click(timeout=5_000)
        except PlaywrightTimeoutError:
            pass  # it went by itself meanwhile
    expect(roots).to_have_count(0)
