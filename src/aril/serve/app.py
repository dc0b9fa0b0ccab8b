"""The web side of ``aril serve``: the page, and its websocket protocol.

Routes: ``GET /`` the page, ``GET /static/<file>`` its script and style, ``GET /api/state``
the state a newly connected page starts from (JSON), ``WS /ws`` the live channel. A server
that listens beyond loopback has a token: the page, the state and the websocket then need
``?token=TOKEN`` (the static files, the package's own code, do not).

Websocket protocol. The server sends binary messages, each one JPEG camera frame, and text
messages, each one JSON object with a ``type``: ``hello`` (first, everything to draw the
current state), ``status`` (every control tick: mode, step, human steps, gripper, measured
control rate), ``point`` (one uncertainty of the trace), ``episode`` / ``ended``, ``alarm``
(the score, the threshold, and with a ``dae_rollout`` gate the imagined rollout),
``takeover``, ``saved`` (a demonstration is on disk), ``model`` (training / ready / live /
failed), ``note`` and ``error``.

The page sends text messages: ``{"type": "key", "key": K, "down": true|false}`` for a teleop
key (:data:`aril.serve.teleop.KEYMAP`), and ``{"type": "key", "key": K, "down": true, "held":
true}`` once a key has stayed down the hello's ``repeat_delay_ms`` by the page's clock (it
then steps until its keyup), ``{"type": "takeover"}`` and ``{"type": "done"}``.
Anything else (not JSON, not an object, an unknown type or key, a binary message) is
ignored with one log line and an ``error`` message back; nothing reaches the dataset. A
websocket that goes away lets go of the keys it held.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import secrets
from collections import deque
from collections.abc import AsyncIterator, Callable
from importlib import resources
from typing import Any

from fastapi import FastAPI, Request, WebSocket
from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import HTTPConnection

from aril.serve.session import Session
from aril.serve.teleop import TeleopError

log = logging.getLogger(__name__)

MAX_QUEUED_EVENTS = 2000
"""A page this many events behind (a stalled tab) is disconnected rather than buffered."""

MAX_MESSAGE_BYTES = 4096
"""The page's messages are a few dozen bytes; longer ones are refused by the server."""

LOOPBACK_NAMES = ["127.0.0.1", "localhost", "::1", "[::1]"]

_STATIC = {"app.js": "text/javascript", "style.css": "text/css"}


class MalformedMessageError(ValueError):
    """A message from the page that is not part of the protocol."""


class _Client:
    """One connected page: its websocket and what is waiting to be sent to it."""

    def __init__(self, ws: WebSocket, peer: str) -> None:
        self.ws = ws
        self.peer = peer
        self.events: deque[str] = deque()
        self.frame: bytes | None = None  # only the newest frame is worth sending
        self.wake = asyncio.Event()
        self.overflowed = False
        self.closing: asyncio.Future[None] | None = None

    def queue(self, text: str) -> None:
        """Queue ``text`` for the page (on the server's event loop).

        A page :data:`MAX_QUEUED_EVENTS` behind is not reading: ``text`` is dropped, and
        the first time, the page is disconnected.
        """
        if len(self.events) >= MAX_QUEUED_EVENTS:
            if not self.overflowed:
                self.overflowed = True
                log.warning("page at %s stopped reading; disconnecting it", self.peer)
                self.closing = asyncio.ensure_future(self.ws.close(code=1013))
                # The close waits for the page to read; if the connection is cut meanwhile
                # it fails, and that is expected, not an error to report.
                self.closing.add_done_callback(lambda f: f.cancelled() or f.exception())
            return
        self.events.append(text)
        self.wake.set()

    async def pump(self) -> None:
        """Send what is queued, events first, for as long as the websocket is open."""
        try:
            while True:
                await self.wake.wait()
                self.wake.clear()
                while self.events:
                    await self.ws.send_text(self.events.popleft())
                if self.frame is not None:
                    frame, self.frame = self.frame, None
                    await self.ws.send_bytes(frame)
        except asyncio.CancelledError:
            raise
        except Exception:  # the page went away: the receiving side notices and logs it
            return


class Hub:
    """Fans the session's events and frames out to every connected page.

    :meth:`publish` and :meth:`publish_frame` may be called from any thread; the sending
    happens on the server's event loop.
    """

    def __init__(self) -> None:
        self._loop: asyncio.AbstractEventLoop | None = None
        self._clients: set[_Client] = set()
        self._last_frame: bytes | None = None  # what a page that connects sees first

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        """Send through ``loop`` (the server's)."""
        self._loop = loop

    def watching(self) -> bool:
        """Whether any page is connected (frames are rendered only then)."""
        return bool(self._clients)

    def publish(self, event: dict[str, Any]) -> None:
        """Queue ``event`` for every page."""
        if self._loop is not None and self._clients:
            with contextlib.suppress(RuntimeError):  # the loop closed: shutting down
                self._loop.call_soon_threadsafe(self._fan_out, event)

    def publish_frame(self, jpeg: bytes) -> None:
        """Offer ``jpeg`` to every page (a page that has not taken the last one skips it)."""
        self._last_frame = jpeg
        if self._loop is not None and self._clients:
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._fan_out_frame, jpeg)

    def add(self, client: _Client) -> None:
        client.frame = self._last_frame
        self._clients.add(client)

    def remove(self, client: _Client) -> None:
        self._clients.discard(client)

    def _fan_out(self, event: dict[str, Any]) -> None:
        text = json.dumps(event, allow_nan=False)
        for c in list(self._clients):
            c.queue(text)

    def _fan_out_frame(self, jpeg: bytes) -> None:
        for c in self._clients:
            c.frame = jpeg
            c.wake.set()


def _peer(conn: HTTPConnection) -> str:
    c = conn.client
    return f"{c.host}:{c.port}" if c is not None else "unknown peer"


def _short(text: str, n: int = 80) -> str:
    return repr(text if len(text) <= n else text[:n] + "...")


def handle_message(session: Session, peer: str, text: str) -> None:
    """Act on one text message from the page at ``peer``.

    Raises:
        MalformedMessageError: the message is not part of the protocol.
        TeleopError: a key the teleop source does not take.
    """
    try:
        msg = json.loads(text)
    except (ValueError, RecursionError) as e:
        # Python's parser recurses once per nesting level, so "[[[[..." a few thousand deep
        # (well within MAX_MESSAGE_BYTES) raises RecursionError, not a JSONDecodeError.
        if isinstance(e, json.JSONDecodeError):
            why = e.msg
        elif isinstance(e, RecursionError):
            why = "nested too deeply"
        else:  # an integer of more digits than int() converts, say
            why = str(e)
        raise MalformedMessageError(f"not JSON ({why}): {_short(text)}") from None
    if not isinstance(msg, dict):
        raise MalformedMessageError(f"not a JSON object: {_short(text)}")
    kind = msg.get("type")
    if kind == "key":
        key, down, held = msg.get("key"), msg.get("down"), msg.get("held", False)
        if not isinstance(key, str) or not isinstance(down, bool):
            raise MalformedMessageError(
                f'a key message needs "key" (a string) and "down" (true or false): {_short(text)}'
            )
        if not isinstance(held, bool) or (held and not down):
            raise MalformedMessageError(
                f'a key message\'s "held" is true or false, and true only with "down": '
                f"{_short(text)}"
            )
        session.key(peer, key, down, held)
    elif kind == "takeover":
        session.request_takeover(f"the page at {peer}")
    elif kind == "done":
        session.request_done(f"the page at {peer}")
    else:
        raise MalformedMessageError(f"unknown message type {kind!r}: {_short(text)}")


def create_app(
    session: Session,
    hub: Hub,
    allowed_hosts: list[str] | None = None,
    on_ready: Callable[[], None] = lambda: None,
    token: str | None = None,
) -> FastAPI:
    """The FastAPI app of ``session``; the session starts and stops with it.

    Args:
        session: the session to serve.
        hub: what carries the session's events to the pages (already wired to it).
        allowed_hosts: ``Host`` names accepted (default: loopback names only, so that a web
            page elsewhere cannot reach the server through DNS rebinding).
        on_ready: called once the server takes connections.
        token: a secret that requests for the page, the state and the websocket must
            carry as ``?token=TOKEN`` (``None``: none needed). A server that accepts any
            ``Host`` needs one: otherwise a page elsewhere whose name is made to resolve to
            this server (DNS rebinding) is same-origin with it and passes the origin check.

    The session must be started already (so that its start-up errors reach the command
    line as one line); it is stopped when the app shuts down.
    """

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        hub.attach(asyncio.get_running_loop())
        on_ready()
        yield
        await asyncio.to_thread(session.stop)

    app = FastAPI(title="aril serve", lifespan=lifespan, docs_url=None, redoc_url=None)
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=allowed_hosts or LOOPBACK_NAMES)
    files = resources.files("aril.serve") / "static"
    nocache = {"Cache-Control": "no-store"}

    def refusal(conn: HTTPConnection) -> str | None:
        """Why ``conn`` lacks the token (``None``: it has it, or none is needed)."""
        if token is None:
            return None
        given = conn.query_params.get("token")
        if given is None:
            return "no token"
        return None if secrets.compare_digest(given.encode(), token.encode()) else "wrong token"

    def forbidden(request: Request, why: str) -> Response:
        peer = _peer(request)
        log.warning("refused %s to %s: %s", request.url.path, peer, why)
        return PlainTextResponse(
            f"403 Forbidden: {why}; open the URL aril serve printed (with its ?token=)",
            status_code=403,
            headers=nocache,
        )

    @app.get("/")
    def index(request: Request) -> Response:
        if (why := refusal(request)) is not None:
            return forbidden(request, why)
        return HTMLResponse((files / "index.html").read_text(), headers=nocache)

    @app.get("/static/{name}")
    def static(name: str) -> Response:
        if name not in _STATIC:
            return Response(status_code=404)
        return Response((files / name).read_bytes(), media_type=_STATIC[name], headers=nocache)

    @app.get("/api/state")
    def state(request: Request) -> Response:
        if (why := refusal(request)) is not None:
            return forbidden(request, why)
        return JSONResponse(session.hello())

    @app.websocket("/ws")
    async def websocket(ws: WebSocket) -> None:
        peer = _peer(ws)
        origin, host = ws.headers.get("origin"), ws.headers.get("host")
        # Browsers send their page's origin; a page served by another site must not drive
        # the robot (websockets are not covered by the same-origin policy).
        if origin is not None and origin not in (f"http://{host}", f"https://{host}"):
            log.warning("refused a websocket from %s: foreign origin %r", peer, origin)
            await ws.close(code=1008)
            return
        if (why := refusal(ws)) is not None:
            log.warning("refused a websocket from %s: %s", peer, why)
            await ws.close(code=1008)  # policy violation (before the handshake: HTTP 403)
            return
        await ws.accept()
        client = _Client(ws, peer)
        # Queue events from now on, so that none falls between the hello and the first
        # event (one already in the hello's trace is merely drawn twice).
        hub.add(client)
        await ws.send_text(json.dumps(session.hello(), allow_nan=False))
        log.info("page connected from %s", peer)
        pump = asyncio.create_task(client.pump())
        code: int | None = None
        try:
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    code = msg.get("code")
                    break
                if client.overflowed:
                    # Let go for not reading: what it still sends would only queue more
                    # replies, so it is neither acted on nor read any further.
                    break
                text = msg.get("text")
                if text is None:
                    _reject(client, "ignored a malformed message", "a binary message")
                    continue
                try:
                    handle_message(session, peer, text)
                except MalformedMessageError as e:
                    _reject(client, "ignored a malformed message", str(e))
                except TeleopError as e:
                    _reject(client, "ignored a key", str(e))
        finally:
            pump.cancel()
            hub.remove(client)
            released = session.release_keys(peer)
            # Whether the page closed it or the connection was cut, it is handled the same
            # (uvicorn reports 1005 for both a bare close frame and a lost connection).
            how = (
                "let go (it stopped reading)"
                if code is None and client.overflowed
                else f"disconnected (code {code})"
            )
            held = f"; released its keys {released}" if released else ""
            during = (
                "; the human segment waits for Done (nothing recorded yet)"
                if session.mode.value == "human" and session.teleop.takes_keys
                else ""
            )
            log.info("websocket from %s %s%s%s", peer, how, held, during)

    return app


def _reject(client: _Client, what: str, why: str) -> None:
    """Log a refused message (one line) and tell the page that sent it."""
    log.warning("%s from %s: %s", what, client.peer, why)
    # Bounded as every other event: a page that sends garbage and never reads is let go.
    client.queue(json.dumps({"type": "error", "message": f"{what}: {why}"}))


__all__ = ["Hub", "MalformedMessageError", "create_app", "handle_message"]
