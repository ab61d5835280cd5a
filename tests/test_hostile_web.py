"""Hostile input against the dashboard's web side (issue 10, items 1 and 2).

- Script injection: a configuration name or a file name that is HTML must show as text, in an
  upload and in data given to ``fjrtune serve --frf``; a page-level ``window.alert`` recorder and
  a dialog listener see that no script ran, and the DOM holds no element made from the name.
- Foreign pages: the websocket refuses a handshake whose Origin is not the page's own (a site on
  the internet, another local port), from Python's ``websockets`` client and from Chromium; the
  dashboard's own page and a client without Origin (not a browser) connect.

Browser tests leave the 3D arm out (``show_robot=False``): they do not need it.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import html
import http.server
import threading
from pathlib import Path

import msgspec
import pytest
import viser
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from e2e import free_port  # the tests' server helpers
from fjrtune.app.dashboard import Dashboard
from fjrtune.app.markup import literal
from fjrtune.app.origin import refusal
from fjrtune.app.datasets import load_datasets
from fjrtune.solver.frf import FRFData

# the payloads: the backtick closed the inline code the Data line put names in
HOSTILE_CONFIG = '`<iframe srcdoc="<img src=x onerror=parent.alert(1)>"></iframe>` x'
HOSTILE_FILE = '<iframe srcdoc="<img src=x onerror=parent.alert(2)>">.csv'
INJECTED = "iframe[srcdoc], img[src='x']"  # what the payloads would add to the page

CAMERA = {  # what viser's client sends first; the server sets the tab up on it
    "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [3.0, 0.0, 1.0], "fov": 1.0,
    "near": 0.01, "far": 100.0, "image_height": 600, "image_width": 800, "look_at": [0.0, 0.0, 0.0],
    "up_direction": [0.0, 0.0, 1.0],
}


# --- the two helpers, without a browser ----------------------------------------------------


def test_literal_turns_markup_into_references():
    assert literal("<b>J0.6</b>") == "&#60;b&#62;J0&#46;6&#60;&#47;b&#62;"
    assert literal("θ 1 ä") == "θ 1 ä"  # letters, digits, spaces and non-ASCII stay
    assert literal("`x` *y* [z](javascript:1)") == "&#96;x&#96; &#42;y&#42; &#91;z&#93;&#40;javascript&#58;1&#41;"
    assert html.unescape(literal(HOSTILE_CONFIG)) == HOSTILE_CONFIG
    assert not set(literal(HOSTILE_FILE)) & set("<>\"'`")


@pytest.mark.parametrize(
    "host, origin, loopback_only, refused",
    [
        ("127.0.0.1:8080", "http://127.0.0.1:8080", True, False),
        ("localhost:8080", "http://localhost:8080", True, False),
        ("[::1]:8080", "http://[::1]:8080", True, False),
        ("127.0.0.1:8080", None, True, False),  # not a browser
        ("127.0.0.1:8080", "http://evil.example", True, True),
        ("127.0.0.1:8080", "http://127.0.0.1:9000", True, True),  # another local port
        ("127.0.0.1:8080", "http://localhost:8080", True, True),  # another origin, same machine
        ("127.0.0.1:8080", "null", True, True),  # a sandboxed frame or a file:// page
        ("evil.example:8080", "http://evil.example:8080", True, True),  # DNS rebinding to loopback
        ("robot-pc:8080", "http://robot-pc:8080", False, False),  # --host 0.0.0.0, by name
        ("robot-pc:8080", "http://evil.example", False, True),
    ],
)
def test_refusal(host, origin, loopback_only, refused):
    headers = {"Host": host} | ({"Origin": origin} if origin is not None else {})
    assert (refusal(headers, loopback_only) is not None) == refused


# --- a server, and raw websocket clients -----------------------------------------------------


@pytest.fixture(scope="module")
def app():
    dashboard = Dashboard(load_datasets(), port=free_port(), show_robot=False)
    yield dashboard
    dashboard.stop()


async def open_tab(app: Dashboard, origin: str | None) -> tuple[int, int]:
    """Connect as viser's client does; returns (sessions the server made for it, bytes received)."""
    before = set(app.sessions)
    url = f"ws://127.0.0.1:{app.server.get_port()}"
    async with connect(url, origin=origin, subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
        await ws.send(msgspec.msgpack.encode(CAMERA))
        received = 0
        while not set(app.sessions) - before or received < 10_000:  # the tab's GUI arrives
            received += len(await asyncio.wait_for(ws.recv(), 30))
        return len(set(app.sessions) - before), received


def test_a_foreign_origin_is_refused_before_any_message(app, capfd):
    before = set(app.sessions)
    with pytest.raises(InvalidStatus) as refused:
        asyncio.run(open_tab(app, "http://evil.example"))
    assert refused.value.response.status_code == 403
    assert not set(app.sessions) - before  # no tab was set up, so no GUI state was sent
    assert "websocket refused: Origin 'http://evil.example'" in capfd.readouterr().err


@pytest.mark.parametrize("origin", ["same", None], ids=["same-origin", "no-origin"])
def test_the_pages_own_origin_and_a_non_browser_client_connect(app, origin):
    if origin == "same":
        origin = f"http://127.0.0.1:{app.server.get_port()}"
    sessions, received = asyncio.run(open_tab(app, origin))
    assert sessions == 1 and received >= 10_000


def test_refusal_of_repeated_and_unreadable_headers():
    from websockets.datastructures import Headers

    own = "http://127.0.0.1:8080"
    twice = Headers([("Host", "127.0.0.1:8080"), ("Origin", own), ("Origin", own)])
    assert "2 Origin headers" in refusal(twice, True)
    assert "2 Host headers" in refusal(Headers([("Host", "127.0.0.1:8080"), ("Host", "127.0.0.1:8080")]), True)
    assert refusal(Headers([("Host", "127.0.0.1:8080"), ("Origin", own)]), True) is None  # once each: as before
    assert "is not a URL" in refusal({"Host": "127.0.0.1:8080", "Origin": "http://[::1"}, True)
    assert "is not a host name" in refusal({"Host": "[::1"}, False)


def raw_request(port: int, lines: list[str]) -> bytes:
    """Send one HTTP/1.1 request (header lines after the request line) and return the status line."""
    import socket

    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        head = b""
        while b"\r\n" not in head:
            chunk = sock.recv(4096)
            if not chunk:
                break
            head += chunk
    return head.split(b"\r\n", 1)[0]


UPGRADE = ["Upgrade: websocket", "Connection: Upgrade", "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
           "Sec-WebSocket-Version: 13"]


@pytest.mark.parametrize("kind", ["websocket", "page"])
@pytest.mark.parametrize("header", ["Origin", "Host", "Upgrade"])
def test_a_repeated_header_is_refused_with_403_and_logged(app, capfd, header, kind):
    # Issue "Hardening, round 2", item 7: two Origin headers raised inside the origin check, which
    # websockets answered with 500 and nothing in the log.
    port = app.server.get_port()
    host = f"127.0.0.1:{port}"
    headers = {"Host": [f"Host: {host}"], "Origin": [f"Origin: http://{host}"],
               "Upgrade": UPGRADE[:1] if kind == "websocket" else []}
    headers[header] = headers[header] * 2 or [f"{header}: websocket"] * 2
    lines = ["GET / HTTP/1.1", *headers["Host"], *headers["Origin"], *headers["Upgrade"]]
    if kind == "websocket" or header == "Upgrade":
        lines += UPGRADE[1:]
    before = set(app.sessions)
    assert raw_request(port, lines) == b"HTTP/1.1 403 Forbidden"
    assert not set(app.sessions) - before  # (an earlier test's tab may be closing meanwhile)
    assert f"request refused: the request has 2 {header} headers" in capfd.readouterr().err


def test_the_page_is_still_served_to_a_plain_request(app):
    port = app.server.get_port()
    assert raw_request(port, ["GET / HTTP/1.1", f"Host: 127.0.0.1:{port}"]) == b"HTTP/1.1 200 OK"


# --- in Chromium ------------------------------------------------------------------------------

playwright_sync = pytest.importorskip("playwright.sync_api")
from playwright.sync_api import expect  # noqa: E402
from e2e import CHROMIUM, small_upload, wait_until  # noqa: E402 - the browser tests' helpers (the browser fixture: conftest.py)

needs_chromium = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="needs Debian's chromium package")

RECORD_ALERTS = "window.__alerts = []; window.alert = (m) => window.__alerts.push(String(m));"

PROBE = """([url, protocol]) => new Promise((resolve) => {
    const ws = new WebSocket(url, [protocol]);
    ws.onmessage = () => { resolve('read the server'); ws.close(); };
    ws.onerror = () => resolve('refused');
})"""


@pytest.fixture
def tab(app, browser):
    """A fresh tab on ``app``'s page (with the alert recorder), and the dialogs it opened."""
    context = browser.new_context(viewport={"width": 1300, "height": 850})
    pg = context.new_page()
    pg.dialogs = []
    pg.on("dialog", lambda d: (pg.dialogs.append(d.message), d.dismiss()))
    pg.add_init_script(RECORD_ALERTS)
    yield pg
    context.close()


def open_page(pg, app: Dashboard):
    """Load the dashboard and wait for the tab's first design; returns the tab's session."""
    known = set(app.sessions)
    pg.goto(app.url)
    pg.get_by_text("Upload FRF CSV").wait_for(timeout=60_000)
    session = wait_until(lambda: next((s for c, s in app.sessions.items() if c not in known), None), 30, "the tab's session")
    wait_until(lambda: session.draws > 0, 120, "the first design")
    return session


def hostile_frf(joint: int) -> FRFData:
    """The benchmark joint's two configurations, the first named with the issue's payload."""
    frf = small_upload(joint)
    first, second = frf.configs
    return FRFData([dataclasses.replace(first, name=HOSTILE_CONFIG), second], frf.metadata, None)


def assert_no_script_ran(pg) -> None:
    assert pg.locator(INJECTED).count() == 0
    assert pg.evaluate("window.__alerts") == [] and pg.dialogs == []


def config_name_shown_literally(pg, session) -> None:
    """The hostile configuration name on the page as text: the Data line, the margins table."""
    expect(pg.get_by_text("configurations:").first).to_contain_text(HOSTILE_CONFIG, timeout=30_000)
    wait_until(lambda: session.state.outcome is not None and session.state.outcome.request.frf is session.state.frf, 120, "the design")
    pg.get_by_role("tab", name="Margins").click()
    expect(pg.locator("#fjrtune-margins")).to_contain_text(HOSTILE_CONFIG, timeout=30_000)


@needs_chromium
def test_a_configuration_name_upload_shows_as_text(app, tab):
    session = open_page(tab, app)
    csv = hostile_frf(session.state.joint).to_text().encode()
    tab.locator("input[type=file]").set_input_files(files=[{"name": "measured.csv", "mimeType": "text/csv", "buffer": csv}])
    wait_until(lambda: session.state.frf.source == "measured.csv", 30, "the upload")
    expect(tab.get_by_text("configurations:").first).to_contain_text("measured.csv", timeout=30_000)  # the new Data line
    assert_no_script_ran(tab)
    config_name_shown_literally(tab, session)
    tab.get_by_role("tab", name="Bode L").click()
    expect(tab.locator(".legendtext", has_text="iframe").first).to_contain_text(HOSTILE_CONFIG)
    assert_no_script_ran(tab)


@needs_chromium
def test_a_file_name_upload_shows_as_text(app, tab):
    session = open_page(tab, app)
    csv = small_upload(session.state.joint).to_text().encode()
    tab.locator("input[type=file]").set_input_files(files=[{"name": HOSTILE_FILE, "mimeType": "text/csv", "buffer": csv}])
    wait_until(lambda: session.state.frf.source == HOSTILE_FILE, 30, "the upload")
    expect(tab.get_by_text("configurations:").first).to_contain_text(session.state.frf.names[-1], timeout=30_000)  # the new Data line
    assert_no_script_ran(tab)
    expect(tab.get_by_text("configurations:").first).to_contain_text(HOSTILE_FILE)
    wait_until(lambda: session.state.outcome is not None and session.state.outcome.request.frf is session.state.frf, 120, "the design")
    tab.get_by_role("tab", name="Bode L").click()
    expect(tab.locator(".gtitle").first).to_contain_text(HOSTILE_FILE, timeout=30_000)  # the plot title names the file
    assert_no_script_ran(tab)


@needs_chromium
def test_data_given_to_serve_frf_shows_as_text_in_every_tab(browser, tmp_path):
    # what `fjrtune serve --frf FILE` does: load_datasets(paths), then the dashboard
    path = tmp_path / HOSTILE_FILE
    hostile_frf(3).to_csv(path)
    data = load_datasets([path])
    assert data[3].source == HOSTILE_FILE and data[3].names[0] == HOSTILE_CONFIG
    served = Dashboard(data, port=free_port(), show_robot=False, joint=3)
    context = browser.new_context(viewport={"width": 1300, "height": 850})
    try:
        for _ in range(2):
            pg = context.new_page()
            pg.dialogs = []
            pg.on("dialog", lambda d, pg=pg: (pg.dialogs.append(d.message), d.dismiss()))
            pg.add_init_script(RECORD_ALERTS)
            session = open_page(pg, served)
            data_line = pg.get_by_text("configurations:").first
            expect(data_line).to_contain_text(data[3].names[-1])
            assert_no_script_ran(pg)
            expect(data_line).to_contain_text(HOSTILE_FILE)
            expect(data_line).to_contain_text(HOSTILE_CONFIG)
            config_name_shown_literally(pg, session)
            assert_no_script_ran(pg)
    finally:
        context.close()
        served.stop()


@contextlib.contextmanager
def other_local_page():
    """A plain page served from another loopback port; yields its origin."""

    class Page(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - the http.server name
            body = b"<!DOCTYPE html><title>another local page</title>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Page)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


@needs_chromium
def test_a_foreign_page_cannot_open_the_websocket(app, browser, capfd):
    port = app.server.get_port()
    context = browser.new_context()
    try:
        pg = context.new_page()
        # A page from another local port (another dev server, a notebook): Chromium lets it reach
        # loopback, so the server must refuse. (A page from the internet is also held back by
        # Chromium's own Local Network Access check, unless the user allows it; the server's
        # refusal of such an Origin is tested above with a raw client.)
        with other_local_page() as site:
            pg.goto(f"{site}/")
            assert pg.evaluate(PROBE, [f"ws://127.0.0.1:{port}", f"viser-v{viser.__version__}"]) == "refused"
        assert f"websocket refused: Origin '{site}'" in capfd.readouterr().err
        # the dashboard's own page reads it
        pg.goto(app.url)
        assert pg.evaluate(PROBE, [f"ws://127.0.0.1:{port}", f"viser-v{viser.__version__}"]) == "read the server"
    finally:
        context.close()
