"""The dashboard's websocket accepts only its own pages (same origin).

viser 1.x serves the page and the websocket on one port with ``websockets.asyncio.server.serve``
and accepts a websocket from any ``Origin``: any web page the user has open (another local
port, or a site on the internet) could connect to ``ws://localhost:8080`` and read the whole
GUI state. :func:`viser_server` starts the viser server with a check in front of viser's own
``process_request`` hook, which websockets calls for every HTTP request before the handshake:

- a websocket request whose ``Origin`` is not the ``Host`` it was sent to (scheme http or https)
  is refused with 403 before any GUI message is sent;
- when the server listens on loopback only, the ``Host`` must be a loopback name too
  (``localhost``, ``127.0.0.1``, ``[::1]``), so a page that rebinds its own domain name to
  127.0.0.1 (DNS rebinding) is refused as well;
- a request without ``Origin`` is accepted: browsers always send one with a websocket, so it
  comes from a program on this machine (a test client, a script), which could read the server's
  memory as well;
- any request (page or websocket) that repeats ``Host``, ``Origin`` or ``Upgrade``, or whose
  ``Host`` or ``Origin`` cannot be read as one, is refused with 403 too: a browser sends each
  once, and which of two values counts is not for the server to guess (reading one such header
  used to raise inside the check, which websockets answered with a bare 500).

Every refusal is printed to stderr with its reason.

Page and asset requests (no ``Upgrade: websocket``) are served as before; the browser keeps
another site's pages from reading them.
"""

from __future__ import annotations

import contextlib
import http
import ipaddress
import sys
import threading
from typing import Any, Callable, Iterator
from urllib.parse import urlsplit

LOOPBACK_NAMES = ("localhost",)
# Headers a request must not repeat (RFC 9110: one Host; browsers send one Origin and one Upgrade).
SINGLE_HEADERS = ("Host", "Origin", "Upgrade")

_patch_lock = threading.Lock()


def is_loopback(host: str) -> bool:
    """True for ``localhost`` (and ``*.localhost``) and loopback IP addresses, with or without
    IPv6 brackets."""
    name = host.strip("[]").lower()
    if name in LOOPBACK_NAMES or name.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def repeated_header(headers: Any) -> str | None:
    """Why a request is ambiguous (a header of ``SINGLE_HEADERS`` given more than once), or None.

    Parameters
    ----------
    headers : mapping
        The request's HTTP headers: websockets' ``Headers`` (whose ``get_all`` lists every value
        of a name); a plain mapping holds one value per name.
    """
    get_all = getattr(headers, "get_all", None)
    if get_all is None:
        return None
    for name in SINGLE_HEADERS:
        values = get_all(name)
        if len(values) > 1:
            return f"the request has {len(values)} {name} headers ({', '.join(map(repr, values))}); a browser sends one"
    return None


def refusal(headers: Any, loopback_only: bool) -> str | None:
    """Why a websocket handshake must be refused, or None to accept it.

    Parameters
    ----------
    headers : mapping
        The request's HTTP headers (``Origin``, ``Host``), case-insensitive as websockets gives
        them.
    loopback_only : bool
        The server listens on a loopback address: the ``Host`` must name loopback too.

    Returns
    -------
    str or None
        The reason, in words, or None.
    """
    repeated = repeated_header(headers)
    if repeated is not None:
        return repeated
    host = headers.get("Host") or ""
    try:
        host_name = urlsplit(f"//{host}").hostname or ""
    except ValueError:  # e.g. an unclosed IPv6 bracket
        return f"Host {host!r} is not a host name"
    if loopback_only and not is_loopback(host_name):
        return f"Host {host!r} is not a loopback name, and this server listens on loopback only"
    origin = headers.get("Origin")
    if origin is None:
        return None  # not a browser (browsers always send Origin with a websocket)
    try:
        parts = urlsplit(origin)
    except ValueError:
        return f"Origin {origin!r} is not a URL"
    if parts.scheme not in ("http", "https") or parts.netloc.lower() != host.lower():
        return f"Origin {origin!r} is not this server's page (http://{host})"
    return None


def _checked(process_request: Callable | None, loopback_only: bool) -> Callable:
    """``process_request`` with the checks in front: repeated headers (every request), then the
    origin (websocket requests)."""

    def check(connection: Any, request: Any) -> Any:
        why = repeated_header(request.headers)
        if why is not None:
            print(f"fjrtune: request refused: {why}", file=sys.stderr, flush=True)
            return connection.respond(http.HTTPStatus.FORBIDDEN, f"Refused: {why}.\n")
        if (request.headers.get("Upgrade") or "").lower() == "websocket":
            why = refusal(request.headers, loopback_only)
            if why is not None:
                print(f"fjrtune: websocket refused: {why}", file=sys.stderr, flush=True)
                return connection.respond(http.HTTPStatus.FORBIDDEN, f"Refused: {why}.\n")
        return process_request(connection, request) if process_request is not None else None

    return check


@contextlib.contextmanager
def _checked_serve(loopback_only: bool) -> Iterator[list[bool]]:
    """While active, websockets servers start with the origin check (yields [installed?]).

    viser calls ``websockets.asyncio.server.serve`` from its server thread inside
    ``ViserServer.__init__``, which waits until the socket is bound, so the substitution only
    needs to last for the constructor. The lock keeps two constructions from interleaving.
    """
    import websockets.asyncio.server as ws_server

    installed = [False]
    original = ws_server.serve

    def serve(handler: Any, *args: Any, process_request: Callable | None = None, **kwargs: Any) -> Any:
        installed[0] = True
        return original(handler, *args, process_request=_checked(process_request, loopback_only), **kwargs)

    with _patch_lock:
        ws_server.serve = serve  # type: ignore[assignment, misc]
        try:
            yield installed
        finally:
            ws_server.serve = original  # type: ignore[misc]


def viser_server(host: str, port: int, **kwargs: Any) -> Any:
    """A ``viser.ViserServer`` whose websocket accepts only same-origin connections.

    Parameters
    ----------
    host, port : str, int
        Where to listen; on a loopback host the ``Host`` header must be loopback too.
    **kwargs
        Passed to ``viser.ViserServer`` (``label``, ``verbose``).

    Raises
    ------
    RuntimeError
        If viser did not start its websocket server the way this module expects (a newer viser):
        better no dashboard than one any web page can read.
    """
    import viser

    with _checked_serve(is_loopback(host)) as installed:
        server = viser.ViserServer(host=host, port=port, **kwargs)
    if not installed[0]:
        server.stop()
        raise RuntimeError(
            f"viser {viser.__version__} did not start its websocket through websockets.asyncio.server.serve; "
            "fjrtune's same-origin check (app/origin.py) needs updating"
        )
    return server
