"""The live relay's public WebSocket endpoint, in front of the foxglove-sdk server (no ROS).

The SDK's server accepts only the ``foxglove.sdk.v1`` subprotocol and closes every connection
with no close code (1005) when it stops. This front accepts ``foxglove.sdk.v1`` and
``foxglove.websocket.v1`` (what ``@foxglove/ws-protocol`` 0.8 and Lichtblick before 1.22.1
offer: the same JSON and binary messages), relays each connection frame by frame, unchanged,
to its own connection to the SDK server on a loopback port, and at the end closes each
client with a code (1001, going away) and a reason. A client offering neither subprotocol
gets HTTP 400, as from the SDK.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading

SDK_SUBPROTOCOL = "foxglove.sdk.v1"
SUBPROTOCOLS = (SDK_SUBPROTOCOL, "foxglove.websocket.v1")
GOING_AWAY = 1001
#: how long a client has to answer the close at the end before its connection is cut [s]
CLOSE_TIMEOUT_S = 1.5
#: largest client frame taken (subscribe lists, client messages); the SDK's own limit is larger
MAX_CLIENT_FRAME_BYTES = 16 * 1024 * 1024


class WsFront:
    """``host:port`` (port 0: any free one; see :attr:`port`) relayed to the SDK server on
    ``127.0.0.1:backend_port``. Runs its own event loop thread."""

    def __init__(self, host: str, port: int, backend_port: int):
        self.backend_url = f"ws://127.0.0.1:{backend_port}"
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, name="ws_front",
                                        daemon=True)
        self._thread.start()
        self._conns: set = set()
        self._closing: tuple[int, str] | None = None
        try:
            self.server = self._call(self._serve(host, port), 10.0)
        except BaseException:
            self._stop_loop()
            raise
        self.port = int(self.server.sockets[0].getsockname()[1])

    def _call(self, coro, timeout_s: float):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout_s)

    async def _serve(self, host: str, port: int):
        from websockets.asyncio.server import serve

        return await serve(self._handle, host, port, subprotocols=list(SUBPROTOCOLS),
                           compression=None, max_size=MAX_CLIENT_FRAME_BYTES,
                           close_timeout=CLOSE_TIMEOUT_S)

    async def _handle(self, client) -> None:
        from websockets.asyncio.client import connect

        if self._closing is not None:
            await client.close(*self._closing)
            return
        try:
            backend = await connect(self.backend_url, subprotocols=[SDK_SUBPROTOCOL],
                                    compression=None, max_size=None, open_timeout=5)
        except Exception as exc:  # the SDK server is gone (stopping) or not answering
            await client.close(1011, f"live relay unavailable ({type(exc).__name__})")
            return
        self._conns.add(client)
        try:
            pumps = [asyncio.create_task(self._pump(client, backend)),
                     asyncio.create_task(self._pump(backend, client))]
            _done, pending = await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
            for task in pending:
                task.cancel()
        finally:
            self._conns.discard(client)
            with contextlib.suppress(Exception):
                await backend.close()
            with contextlib.suppress(Exception):
                await client.close(*(self._closing or (GOING_AWAY, "live relay stopped")))

    @staticmethod
    async def _pump(src, dst) -> None:
        with contextlib.suppress(Exception):  # either side closing ends the relay
            async for frame in src:
                await dst.send(frame)

    def close_all(self, reason: str, code: int = GOING_AWAY) -> None:
        """Close every client with ``code`` and ``reason`` (new ones too) and stop listening;
        a client that does not answer the close within CLOSE_TIMEOUT_S is cut."""
        reason = reason.encode()[:120].decode(errors="ignore")  # a close reason: <= 123 bytes

        async def close():
            self._closing = (code, reason)
            self.server.close(close_connections=False)
            conns = list(self._conns)
            if conns:
                await asyncio.wait([asyncio.create_task(c.close(code, reason)) for c in conns],
                                   timeout=CLOSE_TIMEOUT_S + 0.5)
            for c in conns:
                if c.transport is not None and not c.transport.is_closing():
                    c.transport.abort()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.server.wait_closed(), 1.0)

        if self.loop.is_running():
            with contextlib.suppress(Exception):
                self._call(close(), CLOSE_TIMEOUT_S + 3.0)

    def stop(self) -> None:
        self._stop_loop()

    def _stop_loop(self) -> None:
        async def cancel_rest():
            rest = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            for task in rest:
                task.cancel()
            await asyncio.wait(rest, timeout=1.0) if rest else None

        if self.loop.is_running():
            with contextlib.suppress(Exception):
                self._call(cancel_rest(), 2.0)
            self.loop.call_soon_threadsafe(self.loop.stop)
            self._thread.join(5.0)
