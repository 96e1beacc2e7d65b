"""``harness serve``: a policy behind openpi's websocket protocol (msgpack with numpy arrays; metadata
on connect, then one answer per observation), so openpi's own client, RoboArena's and any harness's
``remote`` backbone can evaluate it.

Written on ``websockets`` directly rather than ``openpi_server.WebsocketPolicyServer``: that server
has no way to refuse a client (no API key check), runs inference on its event loop (a second client
or ``/healthz`` waits behind it) and has no clean shutdown. The framing is openpi's own
(``openpi_client.msgpack_numpy``), and the tests check it against openpi's client.
"""

from __future__ import annotations

import asyncio
import hmac
import http
import signal
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

from harness.serving.policy import ObservationError


def _authorised(header: str | None, api_key: str) -> bool:
    # openpi's client sends ``Authorization: Api-Key <key>``; compared in constant time
    return header is not None and hmac.compare_digest(header.encode(), f"Api-Key {api_key}".encode())


async def _run(
    policy: Any,
    host: str,
    port: int,
    api_key: str | None,
    ready: Callable[[int], None],
    stop: asyncio.Event | None = None,
) -> None:
    from openpi_client import msgpack_numpy
    from websockets.asyncio.server import serve

    metadata = policy.metadata()
    lock = threading.Lock()  # one inference at a time: torch's threads are the machine's
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (RuntimeError, ValueError):  # not the main thread (tests): the caller's event stops it
            pass

    def check(connection, request):
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        if api_key is not None and not _authorised(request.headers.get("Authorization"), api_key):
            return connection.respond(
                http.HTTPStatus.UNAUTHORIZED, "a valid 'Authorization: Api-Key <key>' is required\n"
            )
        return None

    def infer(obs: Any) -> dict:
        with lock:
            t0 = time.monotonic()
            out = policy.infer(obs)
            out["server_timing"] = {"infer_ms": (time.monotonic() - t0) * 1000}
            return out

    async def handler(ws) -> None:
        from websockets.exceptions import ConnectionClosed

        packer = msgpack_numpy.Packer()
        await ws.send(packer.pack(metadata))
        while True:
            try:
                message = await ws.recv()
            except ConnectionClosed:
                return
            try:
                if isinstance(message, str):
                    raise ObservationError("observations are msgpack bytes, not text")
                obs = msgpack_numpy.unpackb(message)
                if not isinstance(obs, dict):
                    raise ObservationError(f"an observation is a dict, not {type(obs).__name__}")
                out = await asyncio.to_thread(infer, obs)
            except ObservationError as exc:  # the client's mistake: say what, keep serving others
                await ws.send(f"ObservationError: {exc}")
                await ws.close(code=1008, reason="bad observation")
                return
            except Exception:  # noqa: BLE001 - openpi's convention: the traceback as text, then close
                await ws.send(traceback.format_exc())
                await ws.close(code=1011, reason="internal server error")
                return
            try:
                await ws.send(packer.pack(out))
            except ConnectionClosed:
                return

    async with serve(handler, host, port, compression=None, max_size=None, process_request=check) as server:
        bound = next(iter(server.sockets)).getsockname()[1]
        ready(bound)
        await stop.wait()


def serve(policy: Any, host: str, port: int, api_key: str | None, ready: Callable[[int], None]) -> None:
    """Serve ``policy`` (``metadata()`` / ``infer(obs)``) until SIGINT or SIGTERM; ``ready(port)``
    is called once it listens (port 0 picks a free one)."""
    asyncio.run(_run(policy, host, port, api_key, ready))
