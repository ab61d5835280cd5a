"""The tests' shared fixtures: the solver compiled once per test process; for the browser tests one
Chromium and one dashboard without the 3D arm per test process (xdist worker), shared by the
browser test files it runs; each test file gets its own tab (``page``). Helpers are in :mod:`e2e`."""

from __future__ import annotations

import pytest

from e2e import CHROMIUM, CHROMIUM_ARGS, make_app, open_tab, page_errors, wait_until


@pytest.fixture(scope="session", autouse=True)
def _solver_compiled():
    """The synthesis' interior-point solver compiled (or loaded from numba's cache) once per test
    process before any test: on a fresh clone the first compile takes seconds, which would
    otherwise fall into whichever test designs first (a browser test waiting for its design)."""
    from fjrtune.solver import _ipm

    _ipm.warm()


@pytest.fixture(scope="module")
def browser():
    """Debian's headless Chromium, driven by Playwright; one per test file: while Playwright's
    sync API runs, its event loop is the thread's running loop, and asyncio.run() in a later
    file of the same process (tests/test_app_worker.py) fails ("cannot be called from a running
    event loop"), which a session-wide browser made depend on the order xdist gave the files."""
    playwright_sync = pytest.importorskip("playwright.sync_api")
    with playwright_sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="session")
def app():
    """A dashboard without the 3D arm (``--no-robot``) on a free loopback port."""
    dashboard = make_app(show_robot=False)
    yield dashboard
    dashboard.stop()


@pytest.fixture(scope="module")
def page(app, browser):
    """A tab of :func:`app` after its first design, for the tests of one file; no script error
    on the page by the end (:func:`e2e.page_errors`)."""
    pg = open_tab(app, browser)
    yield pg
    errors = page_errors(pg)
    pg.context.close()
    assert not errors, f"script errors on the page: {errors}"


@pytest.fixture(scope="module")
def robot_page(browser):
    """A tab of a dashboard with the 3D arm (the screenshots and the drumming replay need it)."""
    dashboard = make_app(show_robot=True)
    pg = open_tab(dashboard, browser)
    wait_until(lambda: pg.session.scene is not None, 120, "the 3D arm on the server")
    pg.app = dashboard
    yield pg
    errors = page_errors(pg)
    pg.context.close()
    dashboard.stop()
    assert not errors, f"script errors on the page: {errors}"
