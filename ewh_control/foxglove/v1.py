"""One Foxglove port for both WebSocket subprotocols: `foxglove.sdk.v1` and `foxglove.websocket.v1`.

The Foxglove app speaks foxglove.sdk.v1, which foxglove-sdk's server serves; Lichtblick and the
ws-protocol client libraries speak only foxglove.websocket.v1, which the foxglove-websocket
package serves. Neither library serves the other's subprotocol and each binds its own socket, so
both listen on free ports of 127.0.0.1 and a router on the public port reads each connection's
opening handshake, picks the server by the subprotocols the client offers (foxglove.sdk.v1 when
offered) and relays the bytes both ways unchanged: every handshake and frame is the library's own.

The v1 server runs on an asyncio loop in its own thread; `publish` may be called from any thread
(the ROS executor's). It forwards only channels some v1 client subscribed to, in arrival order, and
keeps at most BACKLOG messages for slow clients (the oldest go first, counted in `dropped`).
"""

from __future__ import annotations

import asyncio
import collections
import logging
import threading
import time
import warnings

from websockets.exceptions import ConnectionClosed

with warnings.catch_warnings():
    # foxglove-websocket 0.1.4 is built on websockets' legacy server API, deprecated since
    # websockets 14 and still shipped by the pinned 17.4: the warning is not this project's to fix.
    warnings.simplefilter("ignore", DeprecationWarning)
    from foxglove_websocket.server import FoxgloveServer, FoxgloveServerListener

SDK = "foxglove.sdk.v1"
V1 = "foxglove.websocket.v1"
BACKLOG = 10_000          # messages held for v1 clients that read slower than the run publishes
HANDSHAKE_S = 10.0        # a connection must send its opening handshake within this [s]
START_S = 10.0
STOP_S = 5.0
CHUNK = 65536
LOG = logging.getLogger("ewh_control.foxglove")   # warnings and errors only reach stderr


def offered_subprotocols(head: bytes) -> list[str]:
    """The Sec-WebSocket-Protocol values of an HTTP opening handshake, in the client's order."""
    offered = []
    for line in head.decode("latin-1").split("\r\n")[1:]:
        name, _, value = line.partition(":")
        if name.strip().lower() == "sec-websocket-protocol":
            offered += [p.strip() for p in value.split(",") if p.strip()]
    return offered


def backend_for(head: bytes) -> str:
    """The subprotocol whose server takes this handshake: foxglove.websocket.v1 only for a client
    that offers it and no foxglove.sdk one; anything else goes to foxglove-sdk, which answers
    (and refuses) it as it would on its own port."""
    offered = offered_subprotocols(head)
    return V1 if V1 in offered and not any(p.startswith("foxglove.sdk.") for p in offered) else SDK


class DualServer(FoxgloveServerListener):
    """The router on `host:port` (0: a free port) in front of foxglove-sdk's server (already
    listening on `host:sdk_port`) and a foxglove.websocket.v1 server of `channels`
    (key -> advertisement without id). Raises OSError when `port` cannot be bound."""

    def __init__(self, name: str, host: str, port: int, sdk_port: int, channels: dict[str, dict]):
        self.dropped = 0
        self._live: frozenset[int] = frozenset()
        self._ids: dict[str, int] = {}
        self._v1 = self._router = self._sender = None
        self._writers: set[asyncio.StreamWriter] = set()
        self._backlog: collections.deque = collections.deque(maxlen=BACKLOG)
        self._loop = asyncio.new_event_loop()
        self._loop.set_exception_handler(_quiet_when_a_client_went)
        self._thread = threading.Thread(target=self._loop.run_forever, name="foxglove-v1", daemon=True)
        self._thread.start()
        try:
            self.port = asyncio.run_coroutine_threadsafe(
                self._start(name, host, port, sdk_port, channels), self._loop).result(START_S)
        except BaseException:
            self.stop()
            raise

    async def _start(self, name, host, port, sdk_port, channels) -> int:
        self._ready = asyncio.Event()
        # A session id of its own lets a reconnecting client tell a new run from the old one.
        self._v1 = FoxgloveServer(host, 0, name, capabilities=[], logger=LOG, session_id=str(time.time_ns()))
        self._v1.set_listener(self)
        self._v1.start()
        opened = await asyncio.wait_for(self._v1.wait_opened(), START_S)
        self._backends = {SDK: sdk_port, V1: opened.sockets[0].getsockname()[1]}
        self._host = host
        for key, channel in channels.items():
            self._ids[key] = await self._v1.add_channel(channel)
        self._router = await asyncio.start_server(self._route, host, port)
        self._sender = asyncio.create_task(self._send())   # held: the loop keeps only a weak reference
        return self._router.sockets[0].getsockname()[1]

    # --- the v1 server's data path ---------------------------------------------------------

    def on_subscribe(self, server, channel_id) -> None:
        self._live = self._live | {channel_id}

    def on_unsubscribe(self, server, channel_id) -> None:
        self._live = self._live - {channel_id}

    def publish(self, key: str, data: bytes) -> None:
        """Send one raw message (its channel's encoding) of channel `key` to the v1 clients that
        subscribed to it, stamped with the wall time it arrived (as a recording's log_time)."""
        channel_id = self._ids[key]
        if channel_id in self._live:
            self._loop.call_soon_threadsafe(self._hold, channel_id, time.time_ns(), data)

    def _hold(self, channel_id: int, stamp_ns: int, data: bytes) -> None:
        if len(self._backlog) == BACKLOG:
            self.dropped += 1
        self._backlog.append((channel_id, stamp_ns, data))
        self._ready.set()

    async def _send(self) -> None:
        while True:
            await self._ready.wait()
            self._ready.clear()
            while self._backlog:
                await self._v1.send_message(*self._backlog.popleft())

    # --- the router ----------------------------------------------------------------------

    async def _route(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers.add(writer)
        upstream = None
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), HANDSHAKE_S)
            up_reader, upstream = await asyncio.open_connection(self._host, self._backends[backend_for(head)])
            self._writers.add(upstream)
            upstream.write(head)
            await asyncio.gather(_pipe(reader, upstream), _pipe(up_reader, writer))
        except (OSError, asyncio.TimeoutError, asyncio.IncompleteReadError, asyncio.LimitOverrunError):
            pass   # a client that went, or never spoke WebSocket: nothing to relay
        finally:
            for w in (writer, upstream):
                if w is not None:
                    self._writers.discard(w)
                    w.close()

    # --- stop ----------------------------------------------------------------------------

    async def _close(self) -> None:
        if self._router is not None:
            self._router.close()
        if self._v1 is not None:   # first, while the relays still carry its closing handshakes
            self._v1.close()
            await self._v1.wait_closed()
        for w in list(self._writers):
            w.close()
        others = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for task in others:
            task.cancel()
        await asyncio.gather(*others, return_exceptions=True)

    def stop(self) -> None:
        """Close every connection and both servers of this object, then its thread."""
        self._live = frozenset()
        if self._loop.is_running():
            try:
                asyncio.run_coroutine_threadsafe(self._close(), self._loop).result(STOP_S)
            except (TimeoutError, asyncio.TimeoutError):
                LOG.warning("foxglove.websocket.v1 server: connections still open after %g s", STOP_S)
            self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(STOP_S)
        if not self._thread.is_alive():
            self._loop.close()
        if self.dropped:
            LOG.warning("foxglove.websocket.v1: %d messages dropped for clients that read too slowly",
                        self.dropped)


def _quiet_when_a_client_went(loop: asyncio.AbstractEventLoop, context: dict) -> None:
    """The loop's error handler: the legacy server leaves the close of a connection whose client
    already went as an unretrieved ConnectionClosed; that is no error, anything else is."""
    if not isinstance(context.get("exception"), ConnectionClosed):
        loop.default_exception_handler(context)


async def _pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
    """Copy until src ends, then end dst (its peer then ends the other direction)."""
    try:
        while chunk := await src.read(CHUNK):
            dst.write(chunk)
            await dst.drain()
    except OSError:
        pass
    finally:
        dst.close()
