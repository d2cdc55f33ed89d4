"""The live view's WebSocket front: the Foxglove WebSocket protocol under both of its names.

foxglove-sdk's server accepts only the subprotocol ``foxglove.sdk.v1``; Lichtblick releases before December 2025
and Foxglove Studio 1.x offer only the older name ``foxglove.websocket.v1`` of the same protocol (Foxglove's own
statement: the two are identical but for the name). The front listens where the user asked, accepts either name, and
relays each client's frames unchanged to the SDK's server on a loopback port of its own, speaking
``foxglove.sdk.v1`` there. A client that offers neither name is refused in the handshake (HTTP 400), as the
SDK does.
"""
from __future__ import annotations

import asyncio
import threading
from typing import Any

from websockets.asyncio.client import connect
from websockets.asyncio.server import serve
from websockets.exceptions import ConnectionClosed, NegotiationError

#: The names of the Foxglove WebSocket protocol the front accepts, the first preferred.
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
#: The name the front speaks to foxglove-sdk's server.
UPSTREAM_SUBPROTOCOL = "foxglove.sdk.v1"
START_TIMEOUT_S = 10.0


def select_subprotocol(connection: Any, offered: Any) -> str:
    """The first of :data:`SUBPROTOCOLS` the client offers; a client offering none is refused."""
    for name in SUBPROTOCOLS:
        if name in offered:
            return name
    raise NegotiationError(f"offer one of the subprotocols {', '.join(SUBPROTOCOLS)}")


class SubprotocolFront:
    """A WebSocket server on ``host:port`` (0: any free port) relaying every client to ``ws://127.0.0.1:
    upstream_port``; its asyncio loop runs in a thread of its own. :meth:`start` returns the bound port
    (OSError when the address cannot be served)."""

    def __init__(self, host: str, port: int, upstream_port: int) -> None:
        self.host, self.requested_port, self.upstream_port = host, port, upstream_port
        self.port = port
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: Any = None
        self._thread: threading.Thread | None = None

    def start(self) -> int:
        loop = asyncio.new_event_loop()
        started = threading.Event()
        failure: list[BaseException] = []

        async def listen() -> Any:
            return await serve(self._relay, self.host, self.requested_port, select_subprotocol=select_subprotocol,
                               max_size=None, compression=None)

        def run() -> None:
            asyncio.set_event_loop(loop)
            try:
                self._server = loop.run_until_complete(listen())
            except BaseException as error:  # noqa: BLE001  (handed to start's caller)
                failure.append(error)
                started.set()
                return
            started.set()
            loop.run_forever()

        self._loop = loop
        self._thread = threading.Thread(target=run, name="foxglove-front", daemon=True)
        self._thread.start()
        if not started.wait(START_TIMEOUT_S):
            raise OSError(f"the WebSocket front did not start within {START_TIMEOUT_S:g} s")
        if failure:
            self._thread.join()
            loop.close()
            self._loop = self._thread = None
            raise failure[0]
        self.port = int(self._server.sockets[0].getsockname()[1])
        return self.port

    async def _relay(self, client: Any) -> None:
        async def pump(source: Any, target: Any) -> None:
            async for frame in source:  # text frames stay text, binary stay binary
                await target.send(frame)

        try:
            async with connect(f"ws://127.0.0.1:{self.upstream_port}", subprotocols=[UPSTREAM_SUBPROTOCOL],
                               max_size=None, compression=None, proxy=None) as upstream:
                directions = [asyncio.ensure_future(pump(client, upstream)),
                              asyncio.ensure_future(pump(upstream, client))]
                _done, pending = await asyncio.wait(directions, return_when=asyncio.FIRST_COMPLETED)
                for task in pending:
                    task.cancel()
        except (ConnectionClosed, OSError):
            pass  # either side went away: the other is closed with it

    def stop(self) -> None:
        """Close the listener and every relayed connection (idempotent)."""
        loop, server = self._loop, self._server
        if loop is None:
            return

        async def close() -> None:
            server.close()
            await server.wait_closed()

        try:
            asyncio.run_coroutine_threadsafe(close(), loop).result(timeout=5.0)
        finally:
            loop.call_soon_threadsafe(loop.stop)
            if self._thread is not None:
                self._thread.join(timeout=5.0)
            loop.close()
            self._loop = self._server = self._thread = None
