"""The operator's browser page, served by the master program (``--operator-web [PORT]``).

One port serves both: ``GET /`` returns the page (``page.html``: both arms drawn, the
master now and the slave as the master sees it, delayed; a drag target and sliders; a
clutch button; the rendered torque, the measured one-way delay and the safety state),
and ``/ws`` is a WebSocket on which the page sends setpoints
``{"target": [q1, q2], "clutch": true}`` (JSON) and receives the master's newest values
(:class:`~common.realtime.operator_sources.feedback.OperatorFeedback`) at 30 Hz.

The server runs its own asyncio loop in a daemon thread: a setpoint goes through
:meth:`~common.world.live_operator.InputMailbox.submit` (checked, counted, newest only)
and the 1 kHz loop never waits for it. The master program runs it in a child process
(:mod:`~.server_process`), so that reading a flood does not take the interpreter from
the loop; in one process (tests) it works the same. It listens on loopback unless
``--operator-host`` says otherwise (and then says so on stderr). Frames above
:data:`~common.world.live_operator.MAX_INPUT_BYTES` are rejected and counted as
``oversize`` (up to :data:`MAX_FRAME_BYTES` without closing the connection; a larger
one closes it before it is read, and is counted too). A connection sending more than
:data:`CONNECTION_RATE_HZ` frames per second has the excess dropped unparsed and counted
``too_frequent`` (:class:`~.rate.RateGate`), and is closed after :data:`FLOOD_DROPS` of
them: reading a flood would take the interpreter from the 1 kHz loop; its address is
then refused for :data:`FLOOD_COOLDOWN_S`. A WebSocket from another web origin is refused
(403): only the page's own, none (a program) and :data:`FOXGLOVE_ORIGINS` are let in.

A client that offers a Foxglove subprotocol (``foxglove.websocket.v1`` or
``foxglove.sdk.v1``) is served the Foxglove WebSocket protocol instead: client publish
of setpoints and Twists (as :mod:`~.foxglove_input`) and the page's view on
:data:`FEEDBACK_TOPIC`; this is what clients speaking only the older name use, since
foxglove-sdk's own server refuses them.
"""

from __future__ import annotations

import asyncio
import contextlib
import http
import threading
import time
from importlib import resources
from typing import Any

import orjson

from common.errors import TeleopError
from common.realtime.operator_sources.feedback import OperatorFeedback
from common.realtime.operator_sources.foxglove_input import ClientChannels
from common.realtime.operator_sources.rate import RateGate

#: The Foxglove WebSocket protocol's names: the original ws-protocol (Lichtblick, older
#: Foxglove Studio builds) and what current foxglove-sdk servers and the app use.
FOXGLOVE_SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")
#: The topic a Foxglove client of this server can subscribe to (what the page shows).
FEEDBACK_TOPIC = "/operator/feedback"
FEEDBACK_SCHEMA = {
    "title": "teleop.OperatorFeedback", "type": "object",
    "properties": {"t": {"type": "number"}, "q_master": {"type": "array"},
                   "q_slave_seen": {"type": ["array", "null"]},
                   "rendered_torque": {"type": "array"}, "tau_op": {"type": "array"},
                   "delay_ms": {"type": ["number", "null"]}, "safety": {"type": "string"},
                   "target": {"type": ["array", "null"]}, "clutch": {"type": "boolean"},
                   "weight": {"type": "number"}, "accepted": {"type": "integer"},
                   "rejected": {"type": "integer"}, "last_error": {"type": "string"},
                   "links": {"type": "array", "description": "link lengths [m]"},
                   "space": {"type": "string", "description": "the target's space: "
                             "joint (angles, rad) or task (the tip position, m)"},
                   "tip": {"type": ["array", "null"], "description": "task space: the "
                           "master's tip position [m]"},
                   "box": {"type": "array", "description": "task space: the workspace box "
                           "[x_min, x_max] [m]"},
                   "max_speed": {"type": "number", "description": "task space: the "
                                 "target's speed limit [m/s]"},
                   "frames_master": {"type": ["array", "null"], "description": "task space:"
                                     " the master's base, joint origins and tip [m]"},
                   "frames_slave": {"type": ["array", "null"], "description": "task space: "
                                    "the same of the slave as the master sees it [m]"}}}


#: Web origins besides the page's own that may open a WebSocket here: the Foxglove and
#: Lichtblick web apps (desktop apps send no Origin, or ``file://``). Any other web page
#: the person has open is refused (403): it could otherwise drive the master from the
#: person's browser (cross-site WebSocket hijacking).
FOXGLOVE_ORIGINS = ("https://app.foxglove.dev", "https://studio.foxglove.dev",
                    "https://lichtblick-suite.github.io")


def _select_subprotocol(connection: Any, offered: Any) -> Any:
    """A Foxglove name if the client offers one (either), else none (the page)."""
    for name in offered:
        if name in FOXGLOVE_SUBPROTOCOLS:
            return name
    return None

#: Largest WebSocket frame read (a larger one closes the connection, counted oversize,
#: before the frame is read: a 1 MB frame costs the master nothing but a header).
MAX_FRAME_BYTES = 64 << 10
#: Frames per second one connection may send; beyond, each is dropped unparsed (counted
#: ``too_frequent``), and after :data:`FLOOD_DROPS` such frames the connection is closed
#: (1008, policy violation; the page reconnects by itself a second later).
CONNECTION_RATE_HZ = 500.0
FLOOD_DROPS = 20
#: After closing a flooding connection, new WebSockets from its address are refused (429,
#: counted ``too_frequent``) for this long: a reconnecting flood costs a refusal, not a
#: handshake and a handler each time.
FLOOD_COOLDOWN_S = 1.0
#: Feedback messages per second to each page.
FEEDBACK_HZ = 30.0
#: channels one Foxglove client may advertise at once (more: the op is refused, counted)
MAX_CHANNELS_PER_CLIENT = 32


def page_html() -> bytes:
    """The operator page (a static file beside this module)."""
    return resources.files(__package__).joinpath("page.html").read_bytes()


class WebSource:
    """The page and its WebSocket (see the module doc); :meth:`close` stops it."""

    def __init__(self, operator: Any, feedback: OperatorFeedback, port: int = 8780,
                 host: str = "127.0.0.1", rt_priority: int = 0,
                 charge: Any = None) -> None:
        try:
            import websockets  # noqa: F401
        except ImportError:
            raise TeleopError("--operator-web needs the optional websockets package: "
                              "pip install -e '.[operator]'") from None
        self.mailbox = operator.mailbox
        self.feedback = feedback
        self.channels = ClientChannels(operator)
        self._client_ids = 0
        self._cooldown: dict[str, float] = {}  # address -> refused until (monotonic s)
        # with the loops under SCHED_FIFO (--rt-priority): this thread above them within
        # a budget, as the subscriber callbacks (common.realtime.rate_loop.PriorityBudget):
        # under the normal scheduler, preempted by any other process while it held the
        # interpreter lock, it made the master's loop wait for the lock (the master missed
        # more ticks than the slave, which has no such thread, on a loaded machine)
        # (``charge``: the caller's own budget, called once per unit of work with
        # time.monotonic_ns(); the operator server's child passes one below the loops)
        self._charge: Any = charge
        if rt_priority and charge is None:
            from common.realtime.rate_loop import PriorityBudget

            self._charge = PriorityBudget(rt_priority, rate_hz=1000.0).charge
        self.host = host
        self.clients = 0
        self._page = page_html()
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Future[None] | None = None
        self.port = port
        self._thread = threading.Thread(target=self._run, name="operator-web", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            raise TeleopError(f"--operator-web: cannot listen on {host}:{port}: "
                              f"{self._error}; pick another port") from None

    # -- the server thread ------------------------------------------------------------

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        with contextlib.suppress(RuntimeError):
            self._loop.run_until_complete(self._serve())

    async def _serve(self) -> None:
        from websockets.asyncio.server import serve

        self._stop = self._loop.create_future()
        try:
            server = await serve(self._handler, self.host, self.port,
                                 process_request=self._http, max_size=MAX_FRAME_BYTES,
                                 compression=None, select_subprotocol=_select_subprotocol,
                                 # closing a flooding connection does not read its backlog:
                                 # its closing handshake times out, and TCP is cut
                                 close_timeout=0.5)
        except OSError as exc:
            self._error = exc
            self._ready.set()
            return
        self.port = server.sockets[0].getsockname()[1]
        self._ready.set()
        async with server:
            await self._stop

    def _pay(self) -> None:
        """One unit of work of this thread against its priority budget (if any)."""
        if self._charge is not None:
            self._charge(time.monotonic_ns())

    def _http(self, connection: Any, request: Any) -> Any:
        self._pay()
        if request.path == "/ws" or (request.path == "/" and "Upgrade" in request.headers):
            address = str(connection.remote_address[0])
            until = self._cooldown.get(address)
            if until is not None:
                if time.monotonic() < until:
                    self.mailbox.reject("too_frequent", f"{address} flooded: cooling down")
                    return connection.respond(http.HTTPStatus.TOO_MANY_REQUESTS,
                                              "flooding: wait\n")
                del self._cooldown[address]
            origins, hosts = (request.headers.get_all(k) for k in ("Origin", "Host"))
            if len(origins) > 1 or len(hosts) > 1 or (origins and not self._origin_allowed(
                    origins[0], hosts[0] if hosts else None)):
                self.mailbox.reject("malformed", f"a WebSocket from origin {origins!r:.100}")
                return connection.respond(http.HTTPStatus.FORBIDDEN, "origin not allowed\n")
            return None  # the WebSocket handshake goes on (a Foxglove client asks for "/")
        if request.path in ("/", "/index.html"):
            from websockets.datastructures import Headers
            from websockets.http11 import Response

            return Response(200, "OK", Headers([
                ("Content-Type", "text/html; charset=utf-8"),
                ("Content-Length", str(len(self._page))), ("Cache-Control", "no-store"),
                ("Connection", "close")]), self._page)
        return connection.respond(http.HTTPStatus.NOT_FOUND, "not found\n")

    async def _handler(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        if ws.subprotocol in FOXGLOVE_SUBPROTOCOLS:
            await self._foxglove(ws)
            return
        self.clients += 1
        sender = asyncio.ensure_future(self._send_feedback(ws))
        gate = RateGate(CONNECTION_RATE_HZ, burst=5.0)
        try:
            async for frame in ws:
                self._pay()
                if gate.allow():
                    self.mailbox.submit(frame, "web")
                elif await self._dropped(ws, gate):  # a flood: unparsed, then closed
                    break
        except ConnectionClosed as exc:
            self._closed(exc)
        finally:
            sender.cancel()
            self.clients -= 1

    async def _dropped(self, ws: Any, gate: RateGate) -> bool:
        """A frame beyond the connection's rate, counted; True once the connection is
        closed for flooding (after :data:`FLOOD_DROPS` of them)."""
        self.mailbox.reject("too_frequent", f"more than {CONNECTION_RATE_HZ:g} frames/s on "
                                            "one connection")
        gate.dropped += 1
        if gate.dropped < FLOOD_DROPS:
            return False
        self._cooldown[str(ws.remote_address[0])] = time.monotonic() + FLOOD_COOLDOWN_S
        await ws.close(1008, "too many messages")
        return True

    def _closed(self, exc: Any) -> None:
        """Count a connection closed for a frame above :data:`MAX_FRAME_BYTES`."""
        if exc.sent is not None and exc.sent.code == 1009:
            self.mailbox.reject("oversize", f"a frame above {MAX_FRAME_BYTES} bytes "
                                            "(connection closed)")

    async def _foxglove(self, ws: Any) -> None:
        """A Foxglove WebSocket client (either subprotocol name): client publish of
        setpoints and Twists (as :class:`~.foxglove_input.FoxgloveInput`), and the page's
        view on :data:`FEEDBACK_TOPIC`."""
        import struct

        from websockets.exceptions import ConnectionClosed

        self._client_ids += 1
        client = self._client_ids
        await ws.send(orjson.dumps({
            "op": "serverInfo", "name": "teleop operator", "capabilities": ["clientPublish"],
            "supportedEncodings": ["json"], "metadata": {}, "sessionId": str(id(self))}).decode())
        await ws.send(orjson.dumps({"op": "advertise", "channels": [{
            "id": 1, "topic": FEEDBACK_TOPIC, "encoding": "json",
            "schemaName": FEEDBACK_SCHEMA["title"], "schemaEncoding": "jsonschema",
            "schema": orjson.dumps(FEEDBACK_SCHEMA).decode()}]}).decode())
        subs: set[int] = set()
        sender = asyncio.ensure_future(self._send_foxglove_feedback(ws, subs))
        gate = RateGate(CONNECTION_RATE_HZ, burst=5.0)
        try:
            async for frame in ws:
                self._pay()
                if not gate.allow():
                    if await self._dropped(ws, gate):
                        break
                    continue
                if isinstance(frame, bytes):
                    if len(frame) >= 5 and frame[0] == 0x01:
                        (channel,) = struct.unpack_from("<I", frame, 1)
                        self.channels.message(client, channel, frame[5:])
                    else:
                        self.mailbox.reject("malformed", "an unknown binary Foxglove frame")
                    continue
                try:
                    op = orjson.loads(frame)
                    kind = op["op"]
                except (orjson.JSONDecodeError, KeyError, TypeError):
                    self.mailbox.reject("malformed", "a Foxglove text frame that is not an op")
                    continue
                if not isinstance(op, dict):
                    self.mailbox.reject("malformed", "a Foxglove text frame that is not an op")
                    continue
                if kind == "advertise":
                    channels = op.get("channels", [])
                    if len(channels) > MAX_CHANNELS_PER_CLIENT:
                        self.mailbox.reject("malformed", "too many channels advertised")
                        continue
                    for ch in channels:
                        self.channels.advertise(client, int(ch["id"]), str(ch["topic"]),
                                                str(ch.get("schemaName", "")))
                elif kind == "unadvertise":
                    for cid in op.get("channelIds", []):
                        self.channels.unadvertise(client, int(cid))
                elif kind == "subscribe":
                    subs.update(int(s["id"]) for s in op.get("subscriptions", [])
                                if s.get("channelId") == 1)
                elif kind == "unsubscribe":
                    subs.difference_update(int(i) for i in op.get("subscriptionIds", []))
        except ConnectionClosed as exc:
            self._closed(exc)
        except (KeyError, TypeError, ValueError, AttributeError):
            # a malformed op (AttributeError: a list item that is not an object): counted,
            # the connection closed
            self.mailbox.reject("malformed", "a malformed Foxglove op")
        finally:
            sender.cancel()
            self.channels.unadvertise(client)

    async def _send_foxglove_feedback(self, ws: Any, subs: set[int]) -> None:
        import struct

        period = 1.0 / FEEDBACK_HZ
        with contextlib.suppress(Exception):
            while True:
                view = self.feedback.view()
                if view is not None and subs:
                    self._pay()
                    data = orjson.dumps(view)
                    for sub in list(subs):
                        await ws.send(struct.pack("<BIQ", 0x01, sub, time.time_ns()) + data)
                await asyncio.sleep(period)

    async def _send_feedback(self, ws: Any) -> None:
        period = 1.0 / FEEDBACK_HZ
        with contextlib.suppress(Exception):
            while True:
                view = self.feedback.view()
                if view is not None:
                    self._pay()
                    await ws.send(orjson.dumps(view, option=orjson.OPT_SERIALIZE_NUMPY).decode())
                await asyncio.sleep(period)

    def _origin_allowed(self, origin: str, host: str | None) -> bool:
        """The page's own origin (by a loopback name, or the address it was reached at when
        that is an IP address: a DNS name there could be a rebinding attack), a desktop
        app (``null``, ``file://``) or :data:`FOXGLOVE_ORIGINS`."""
        import ipaddress

        own = {f"http://{h}:{self.port}" for h in ("127.0.0.1", "localhost", "[::1]")}
        if origin in own or origin in ("null", "file://") or origin in FOXGLOVE_ORIGINS:
            return True
        if host is None or origin != f"http://{host}":
            return False
        name = host.rsplit(":", 1)[0].strip("[]")
        try:
            ipaddress.ip_address(name)
        except ValueError:
            return False
        return True

    # -- the caller's side --------------------------------------------------------------

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://{self.host}:{self.port}/"

    def close(self) -> None:
        """Stop the server and its thread."""
        stop = self._stop
        if stop is not None and not stop.done():
            self._loop.call_soon_threadsafe(stop.set_result, None)
        self._thread.join(5.0)
