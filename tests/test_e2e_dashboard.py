"""End-to-end: the dashboard in real headless Chromium (Debian's chromium, driven by Playwright).

The server runs in this process on a free loopback port; the browser talks to it over the
websocket like a user's. Real synthesis throughout.
"""

from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path

import numpy as np
import pytest

playwright_sync = pytest.importorskip("playwright.sync_api")

from fjrtune.app.dashboard import Dashboard  # noqa: E402
from fjrtune.app.state import load_datasets  # noqa: E402
from fjrtune.solver.frf import FRFData  # noqa: E402

CHROMIUM = "/usr/lib/chromium/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run", "--disable-quic",
]

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="needs Debian's chromium package")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def quick_joint(data) -> int:
    """A joint whose design at the default settings is feasible and quick, so the tests wait little."""
    from fjrtune.app.state import TuneSettings, design_one

    for joint, frf in data.items():
        t0 = time.perf_counter()
        try:
            design_one(frf, TuneSettings(), "fjrtune")
        except ValueError:
            continue
        if time.perf_counter() - t0 < 3.0:
            return joint
    pytest.skip("no joint of the data designs at the default settings")


@pytest.fixture(scope="module")
def app():
    data = load_datasets()
    dashboard = Dashboard(data, host="127.0.0.1", port=free_port(), show_robot=True, joint=quick_joint(data))
    yield dashboard
    dashboard.stop()


@pytest.fixture(scope="module")
def browser():
    with playwright_sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def page(app, browser):
    context = browser.new_context(viewport={"width": 1500, "height": 950}, accept_downloads=True)
    pg = context.new_page()
    pg.goto(app.url)
    pg.get_by_text("Upload FRF CSV").wait_for(timeout=60_000)
    session = wait_until(lambda: next(iter(app.sessions.values()), None), 30, "the tab's session")
    wait_until(lambda: session.draws > 0, 120, "the first design")
    pg.session = session
    yield pg
    context.close()


def table_text(pg) -> str:
    pg.get_by_role("tab", name="Margins").click()
    return pg.locator("#fjrtune-margins").inner_text()


PLOT_TABS = ("Bode L", "S T U", "Nyquist", "Margins")


def plot_signature(pg) -> dict[str, list[float]]:
    """Per plot tab, a number per plotly figure shown, from the data the browser renders."""
    out = {}
    for tab in PLOT_TABS:
        pg.get_by_role("tab", name=tab).click()
        out[tab] = wait_until(
            lambda: pg.evaluate(
                """() => Array.from(document.querySelectorAll('.js-plotly-plot')).filter(gd => gd.offsetParent !== null).map(gd =>
                    (gd._fullData || []).reduce((acc, tr) => acc + Array.from(tr.y || []).reduce((a, v) => a + (Number.isFinite(v) ? Math.abs(v) : 0), 0), 0))"""
            ),
            20, f"the plots of tab {tab!r}",
        )
    return out


def move_slider(pg, label: str, presses: int, key: str = "ArrowRight") -> None:
    """Focus the slider's thumb and press arrow keys, as a keyboard user would."""
    fid = pg.locator("label", has_text=label).first.get_attribute("for")
    thumb = pg.locator(f"[id='{fid}'] [role=slider]")
    thumb.focus()
    for _ in range(presses):
        thumb.press(key)


def notification(pg, text: str):
    loc = pg.get_by_text(text).first
    loc.wait_for(timeout=30_000)
    return loc


def small_upload(joint: int, n_freq: int = 80) -> FRFData:
    """Two configurations of the solver's generated benchmark joint, tagged for ``joint``."""
    from fjrtune.solver.plants import benchmark_family

    _, frf = benchmark_family(n_freq=n_freq)
    return FRFData(frf.configs[1:3], {"joint": str(joint), "units": "rad/Nm"}, None)


def test_page_shows_data_plots_and_table(page):
    session = page.session
    names = session.state.frf.names
    data_text = page.locator("text=configurations:").first.inner_text()
    for name in names:
        assert name in data_text
    text = table_text(page)
    for name in names:
        assert name in text
    shown = plot_signature(page)
    assert [len(shown[t]) for t in PLOT_TABS] == [1, 1, 1, 1]
    assert all(v > 0 for values in shown.values() for v in values)


def test_screenshot_for_the_readme(page, tmp_path):
    # The README's docs/screenshot.png is this picture; refresh it with
    # FJRTUNE_SCREENSHOT=docs/screenshot.png python -m pytest tests/test_e2e_dashboard.py -k screenshot
    # (a plain test run writes to a temporary folder and leaves the checkout untouched).
    session = page.session
    page.get_by_role("tab", name="Bode L").click()
    wait_until(lambda: not session.worker.busy, 120, "the last design")
    time.sleep(2.0)
    # viser's own notice about software WebGL (headless Chromium has no GPU) would cover the view
    notice = page.get_by_text("Software WebGL rendering detected")
    if notice.count():
        notice.locator("xpath=ancestor::div[contains(@class, 'Notification-root')][1]").locator("button").first.click()
        notice.wait_for(state="detached", timeout=10_000)
    target = Path(os.environ.get("FJRTUNE_SCREENSHOT", tmp_path / "screenshot.png"))
    target.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(target))
    assert target.stat().st_size > 50_000


def test_moving_a_slider_updates_plots_and_table(page):
    session = page.session
    before_table = table_text(page)
    before_plots = plot_signature(page)
    before_draws = session.draws
    move_slider(page, "g_m", 4)  # 2.0 -> 2.2
    wait_until(lambda: session.state.settings[session.state.joint].gm > 2.1, 10, "the slider value to reach the server")
    wait_until(lambda: session.draws > before_draws and not session.worker.busy, 180, "the redesign")
    wait_until(lambda: table_text(page) != before_table, 20, "the table to change")
    after_plots = wait_until(lambda: (lambda now: now if now != before_plots else None)(plot_signature(page)), 20, "the plots to change")
    for tab in ("Bode L", "S T U", "Nyquist"):
        assert after_plots[tab] != before_plots[tab], tab
    assert "2.2" in page.locator("#fjrtune-margins").inner_text() or session.state.outcome.request.settings.gm == pytest.approx(2.2)
    # Reset spec puts the sliders back to the defaults and shows that design again (from the cache).
    before_draws = session.draws
    page.get_by_role("button", name="Reset spec").click()
    wait_until(lambda: session.draws > before_draws and not session.worker.busy, 60, "the reset design")
    assert session.state.outcome.request.settings.gm == pytest.approx(2.0)
    assert session.gm.value == pytest.approx(2.0)
    page.get_by_text("from the cache").first.wait_for(timeout=20_000)
    assert plot_signature(page)["Bode L"] == before_plots["Bode L"]


def test_upload_good_then_bad_csv(page, tmp_path):
    session = page.session
    joint = session.state.joint
    good = tmp_path / "measured_upload.csv"
    small_upload(joint).to_csv(good)
    page.locator("input[type=file]").set_input_files(str(good))
    notification(page, "FRF data loaded")
    wait_until(lambda: session.state.frf.source == "measured_upload.csv", 10, "the upload to become active")
    wait_until(lambda: session.state.outcome is not None and session.state.outcome.request.frf.source == "measured_upload.csv", 180, "the design on the uploaded data")
    assert "measured_upload.csv" in page.locator("text=configurations:").first.inner_text()

    lines = good.read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line and not line.startswith("#")) + 2
    cells = lines[k].split(",")
    cells[1] = "not-a-number"
    lines[k] = ",".join(cells)
    bad = tmp_path / "broken_upload.csv"
    bad.write_text("\n".join(lines) + "\n")
    page.locator("input[type=file]").set_input_files(str(bad))
    notification(page, "Upload refused: broken_upload.csv")
    body = page.get_by_text(f"line {k + 1}").first.inner_text()
    assert "broken_upload.csv" in body
    assert session.state.frf.source == "measured_upload.csv"  # the previous data stays active


def test_download_gains_names_the_uploaded_file(page, tmp_path):
    session = page.session
    wait_until(lambda: not session.worker.busy and session.state.outcome is not None, 180, "a finished design")
    with page.expect_download(timeout=60_000) as info:
        page.get_by_role("button", name="Download gains").click()
    path = tmp_path / "gains.json"
    info.value.save_as(path)
    doc = json.loads(path.read_text())
    assert doc["format"] == "fjrtune.gains/1"
    assert doc["frf"]["source"] == session.state.frf.source
    expected = session.state.outcome.design.discrete
    np.testing.assert_allclose(doc["discrete"]["num"], expected.num, rtol=1e-12)
    np.testing.assert_allclose(doc["discrete"]["den"], expected.den, rtol=1e-12)


def test_two_tabs_tune_independently(app, browser, page):
    other = browser.new_context(viewport={"width": 1200, "height": 800}).new_page()
    try:
        known = set(app.sessions)
        other.goto(app.url)
        other.get_by_text("Upload FRF CSV").wait_for(timeout=60_000)
        second = wait_until(lambda: next((s for cid, s in app.sessions.items() if cid not in known), None), 30, "a second session")
        wait_until(lambda: second.draws > 0 and not second.worker.busy, 180, "the second tab's first design")
        other.bring_to_front()
        first = page.session
        gm_first = first.state.settings[first.state.joint].gm
        move_slider(other, "g_m", 2, "ArrowLeft")
        wait_until(lambda: second.state.settings[second.state.joint].gm < 2.0, 10, "the second tab's slider")
        assert first.state.settings[first.state.joint].gm == gm_first
        assert second.state.frf is not first.state.frf or second.state.frf.source != "measured_upload.csv"
    finally:
        other.context.close()


# The preview designs all 7 bundled joints; cvxpy may warn "Solution may be inaccurate" on one of
# them (the solver then checks the result on the full grid itself). Not the dashboard's warning.
@pytest.mark.filterwarnings("ignore:Solution may be inaccurate:UserWarning")
def test_drumming_preview_runs_in_a_worker_and_replays(page, tmp_path):
    session = page.session
    page.get_by_text("Drumming preview").first.click()  # open the folder
    page.get_by_role("button", name="Run drumming preview").click()
    # the UI stays live while it runs: a slider move is still served
    move_slider(page, "M_t", 1)
    wait_until(lambda: session.state.settings[session.state.joint].mt > 1.3, 10, "the slider during the preview")
    wait_until(lambda: session.preview.result is not None, 200, "the drumming preview")
    runs = session.preview.result.runs
    assert [r.label for r in runs] == ["fjrtune", "heuristic"]
    page.get_by_role("tab", name="Drumming").click()
    rms = page.locator("#fjrtune-rms").inner_text()
    assert "fjrtune free" in rms and "heuristic impact" in rms
    assert len(page.locator("#fjrtune-rms tbody tr").all()) == 7
    # timeline: scrub, then play and pause
    move_slider(page, "t [s]", 50)
    wait_until(lambda: session.preview.time.value >= 0.5, 10, "the scrubbed time")
    assert session.scene is not None
    np.testing.assert_allclose(session.scene.q, runs[0].pose_at(session.preview.time.value))
    page.get_by_role("button", name="Play", exact=True).click()
    t0 = session.preview.time.value
    wait_until(lambda: session.preview.time.value > t0 + 0.2, 10, "playback to advance")
    page.get_by_role("button", name="Pause", exact=True).click()
    time.sleep(0.5)
    paused = session.preview.time.value
    time.sleep(0.5)
    assert session.preview.time.value == paused
    with page.expect_download(timeout=60_000) as info:
        page.get_by_role("button", name="Download HTML replay").click()
    path = tmp_path / "replay.html"
    info.value.save_as(path)
    text = path.read_text()
    assert text.startswith("<!DOCTYPE html>") and "fjrtune drumming replay" in text and "heuristic" in text
