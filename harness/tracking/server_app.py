"""The tracking server with a bearer token: what ``harness server`` serves on any host but loopback.

MLflow's own ``basic-auth`` app keeps users and permissions in a second database and needs
Flask-WTF; a sweep's workers need one shared secret, not accounts. MLflow's client already sends
``MLFLOW_TRACKING_TOKEN`` as ``Authorization: Bearer <token>`` on every request, so this app is
MLflow's own server (``mlflow.server.fastapi_app``) behind one ASGI check of that header: a request
without the token gets 401 and never reaches the store. ``/health`` stays open (it reads nothing).
The token reaches the server's worker processes in ``HARNESS_SERVER_TOKEN``.

Registered as the ``mlflow.app`` entry point ``harness-token`` (pyproject.toml), which ``mlflow
server --app-name harness-token`` loads.
"""

from __future__ import annotations

import hmac
import os
from collections.abc import Callable
from typing import Any

TOKEN_ENV = "HARNESS_SERVER_TOKEN"
OPEN_PATHS = ("/health",)


class TokenGate:
    """An ASGI app that passes a request to the app ``build()`` returns (built on the first request,
    in the server's worker) only with ``Authorization: Bearer <token>``; with no token it refuses all."""

    def __init__(self, build: Callable[[], Any], token: str | None) -> None:
        self._build, self._inner = build, None
        self._expected = f"Bearer {token}".encode() if token else None  # no token: fail closed

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] == "lifespan":
            return await self._app()(scope, receive, send)
        if scope.get("path") not in OPEN_PATHS:
            given = dict(scope.get("headers") or ()).get(b"authorization", b"")
            if self._expected is None or not hmac.compare_digest(given, self._expected):
                await _refuse(scope, send)
                return
        await self._app()(scope, receive, send)

    def _app(self) -> Any:
        if self._inner is None:
            self._inner = self._build()
        return self._inner


async def _refuse(scope: dict, send: Any) -> None:
    if scope["type"] == "websocket":
        await send({"type": "websocket.close", "code": 1008})
        return
    body = b'{"error_code": "UNAUTHENTICATED", "message": "this tracking server needs MLFLOW_TRACKING_TOKEN"}'
    await send(
        {
            "type": "http.response.start",
            "status": 401,
            "headers": [(b"content-type", b"application/json"), (b"www-authenticate", b"Bearer")],
        }
    )
    await send({"type": "http.response.body", "body": body})


def _mlflow_app() -> Any:
    from mlflow.server.fastapi_app import app as mlflow_app

    return mlflow_app


app = TokenGate(_mlflow_app, os.environ.get(TOKEN_ENV))
