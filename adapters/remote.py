"""A policy served elsewhere, over openpi's websocket protocol: pi0, pi0-FAST, OpenVLA-OFT or GR00T on
a GPU machine, or another harness's ``harness serve``. Evaluation only (``--method zero-shot``).

The client is openpi's own (``openpi_client.websocket_client_policy.WebsocketClientPolicy``); the
harness adds a per-request timeout, one reconnect when a connection drops, and checks on what comes
back, each failure one line naming the server.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from harness.api.backbone import Backbone, Prediction
from harness.api.errors import HarnessError, UsageError
from harness.api.registry import BACKBONES
from harness.api.specs import PolicySpec
from harness.api.wire import BATCH_KEY, keymap


@dataclass
class RemoteConfig:
    """Where the policy server is and how to talk to it. The API key is read from the environment
    variable ``api_key_env`` names, so it is never written into a run's parameters."""

    url: str = "ws://127.0.0.1:8000"
    tag: str = ""  # the row's name; empty: the server's metadata ("name"), else the url
    keymap: str = "harness"  # harness | libero | camera=key,...,state=key,prompt=key
    timeout_s: float = 60.0  # per request
    execute_steps: int = 0  # actions executed per returned chunk; 0: the server's metadata, else all
    batched: str = "auto"  # auto (when the server says it takes batches) | on | off
    api_key_env: str = "HARNESS_REMOTE_API_KEY"

    def validate(self) -> None:
        if not self.url.startswith(("ws://", "wss://")):
            raise UsageError(f"backbone.url {self.url!r} must start with ws:// or wss://")
        if self.timeout_s <= 0:
            raise UsageError(f"backbone.timeout_s {self.timeout_s} must be > 0")
        if self.execute_steps < 0:
            raise UsageError(f"backbone.execute_steps {self.execute_steps} must be >= 0")
        if self.batched not in ("auto", "on", "off"):
            raise UsageError(f"unknown backbone.batched {self.batched!r}; valid: auto, on, off")


def _one_line(text: str) -> str:
    lines = [s.strip() for s in str(text).strip().splitlines() if s.strip()]
    return lines[-1][:300] if lines else "(no message)"


class RemoteError(HarnessError):
    """A remote policy failed: unreachable, too slow, an error on its side, or a malformed answer."""


class _Client:
    """openpi's client with a timeout per request and one reconnect after a dropped connection."""

    def __init__(self, url: str, api_key: str | None, timeout: float, key_env: str) -> None:
        self.url, self.api_key, self.timeout, self.key_env = url, api_key, timeout, key_env
        self.reconnects = 0
        self.policy, self.metadata = self._connect()

    def _connect(self):
        from openpi_client.websocket_client_policy import WebsocketClientPolicy
        from websockets.exceptions import InvalidStatus

        try:
            policy = WebsocketClientPolicy(self.url, api_key=self.api_key)
        except InvalidStatus as exc:
            code = exc.response.status_code
            if code in (401, 403):
                given = "refused the API key in" if self.api_key else "wants an API key: set"
                raise RemoteError(f"remote policy at {self.url} {given} ${self.key_env}") from None
            raise RemoteError(f"remote policy at {self.url} answered HTTP {code} to the handshake") from None
        except (OSError, TimeoutError) as exc:
            raise RemoteError(
                f"remote policy at {self.url} is unreachable: {_one_line(exc) or type(exc).__name__}"
            ) from None
        except Exception as exc:  # noqa: BLE001 - a handshake or metadata the client could not read
            raise RemoteError(
                f"remote policy at {self.url} could not be opened: {type(exc).__name__}: {_one_line(exc)}"
            ) from None
        meta = policy.get_server_metadata()
        if not isinstance(meta, dict):
            raise RemoteError(f"remote policy at {self.url} sent metadata of type {type(meta).__name__}, not a dict")
        return policy, meta

    def infer(self, obs: dict) -> dict:
        from websockets.exceptions import ConnectionClosed

        for attempt in (0, 1):
            try:
                return self._infer(obs)
            except ConnectionClosed as exc:
                if attempt == 1:
                    raise RemoteError(
                        f"connection to remote policy at {self.url} dropped again after a reconnect: {_one_line(exc)}"
                    ) from None
                self.close()
                self.policy, self.metadata = self._connect()  # once: a server restart, a lost socket
                self.reconnects += 1
        raise AssertionError("unreachable")

    def _infer(self, obs: dict) -> dict:
        from openpi_client import msgpack_numpy

        ws = self.policy._ws  # openpi's client has no timeout; its socket and packer are used as it uses them
        ws.send(self.policy._packer.pack(obs))
        try:
            response = ws.recv(timeout=self.timeout)
        except TimeoutError:
            self.close()
            raise RemoteError(
                f"remote policy at {self.url} did not answer within backbone.timeout_s={self.timeout:g} s"
            ) from None
        if isinstance(response, str):  # openpi's servers send a traceback as text, then close
            raise RemoteError(f"remote policy at {self.url} failed: {_one_line(response)}")
        out = msgpack_numpy.unpackb(response)
        if not isinstance(out, dict) or "actions" not in out:
            keys = ", ".join(map(str, out)) if isinstance(out, dict) else type(out).__name__
            raise RemoteError(f"remote policy at {self.url} answered without 'actions' (got: {keys})")
        return out

    def close(self) -> None:
        try:
            self.policy._ws.close()
        except Exception:  # noqa: BLE001 - closing a dead socket
            pass


@BACKBONES.register("remote")
class RemoteBackbone(Backbone):
    """Any policy behind openpi's websocket protocol, evaluated on the harness's suites (zero-shot only)."""

    Config = RemoteConfig
    evaluation_only = True  # no gradients reach a remote policy
    pretrainable = False  # its pretraining happened wherever it was trained

    def __init__(self, spec: PolicySpec, cfg: RemoteConfig) -> None:
        super().__init__(spec, cfg)
        self.keys = keymap(cfg.keymap, spec.obs.cameras)
        self.client = _Client(cfg.url, os.environ.get(cfg.api_key_env) or None, cfg.timeout_s, cfg.api_key_env)
        meta = self.client.metadata
        self.metadata = meta
        dim = meta.get("action_dim")
        if dim is not None and int(dim) != spec.action.dim:
            raise RemoteError(
                f"remote policy at {cfg.url} outputs {int(dim)}-D actions; this suite's actions are {spec.action.dim}-D"
            )
        self.action_horizon = int(meta.get("action_horizon", 1) or 1)
        steps = cfg.execute_steps or int(meta.get("execute_steps", 0) or 0)
        self.execute_steps = steps or 10**9  # no setting anywhere: the whole chunk, then ask again
        self.temporal_ensemble = None if cfg.execute_steps else meta.get("temporal_ensemble")
        self.obs_window = int(meta.get("obs_window", 1) or 1)
        if self.obs_window > 1 and self.keys.history is None:
            raise UsageError(f"the server observes {self.obs_window} frames; only key map 'harness' carries history")
        size = meta.get("image_size")
        self.image_size = int(size) if size else None
        self.batched = cfg.batched == "on" or (cfg.batched == "auto" and bool(meta.get("batched")))
        self.row_name = cfg.tag or str(meta.get("name") or cfg.url)
        self._timing: dict[str, list[float]] = {"infer_ms": [], "roundtrip_ms": []}

    # -- evaluation -------------------------------------------------------------------------------
    def predict(self, batch, *, sample=False, generator=None, with_features=False, with_confidence=True) -> Prediction:
        if with_features:
            raise HarnessError("backbone remote has no features: it is evaluation-only")
        obs = self._observations(batch)
        if self.batched:
            n = len(obs[self.keys.prompt])
            chunks = self._actions(self._request({**obs, BATCH_KEY: n}), batch=n)
        else:
            rows = [{k: v[i] for k, v in obs.items()} for i in range(batch["state"].shape[0])]
            chunks = np.stack([self._actions(self._request(o), batch=None) for o in rows])
        return Prediction(actions=torch.from_numpy(chunks.astype(np.float32)))

    def _observations(self, batch: dict) -> dict[str, Any]:
        images = batch["images"].cpu().numpy()  # (B, cameras, H, W, 3) uint8
        index = {c: i for i, c in enumerate(self.spec.obs.cameras)}
        obs: dict[str, Any] = {key: self._resized(images[:, index[cam]]) for cam, key in self.keys.cameras}
        if "history" in batch and self.keys.history:
            hist = batch["history"].cpu().numpy()  # (B, W-1, cameras, H, W, 3)
            for cam, _ in self.keys.cameras:
                frames = hist[:, :, index[cam]]
                b, w = frames.shape[:2]
                flat = self._resized(frames.reshape(b * w, *frames.shape[2:]))
                obs[f"{self.keys.history}/{cam}"] = flat.reshape(b, w, *flat.shape[1:])
        obs[self.keys.state] = batch["state"].cpu().numpy().astype(np.float32)
        obs[self.keys.prompt] = [self.spec.instructions[int(i)] for i in batch["instruction"]]
        return obs

    def _resized(self, images: np.ndarray) -> np.ndarray:
        """Images (N, H, W, 3) at the server's ``image_size`` (openpi's resize-with-pad), as they are
        when it names none or they already have it."""
        if self.image_size is None or images.shape[1:3] == (self.image_size, self.image_size):
            return np.ascontiguousarray(images)
        from openpi_client.image_tools import resize_with_pad

        return np.stack([resize_with_pad(im, self.image_size, self.image_size) for im in images])

    def _request(self, obs: dict) -> dict:
        t0 = time.perf_counter()
        out = self.client.infer(obs)
        self._timing["roundtrip_ms"].append((time.perf_counter() - t0) * 1000)
        infer_ms = (
            (out.get("server_timing") or {}).get("infer_ms") if isinstance(out.get("server_timing"), dict) else None
        )
        if infer_ms is not None:
            self._timing["infer_ms"].append(float(infer_ms))
        return out

    def _actions(self, out: dict, batch: int | None) -> np.ndarray:
        actions = np.asarray(out["actions"])
        dim = self.spec.action.dim
        want = f"(chunk, {dim})" if batch is None else f"({batch}, chunk, {dim})"
        ok = actions.ndim == (2 if batch is None else 3) and actions.shape[-1] == dim
        if batch is not None:
            ok = ok and actions.shape[0] == batch
        if not ok or not np.issubdtype(actions.dtype, np.number) or actions.shape[-2] < 1:
            raise RemoteError(
                f"remote policy at {self.cfg.url} returned actions of shape {tuple(actions.shape)} "
                f"({actions.dtype}); expected {want}"
            )
        if not np.isfinite(actions).all():
            raise RemoteError(f"remote policy at {self.cfg.url} returned non-finite actions")
        return actions

    def eval_metrics(self) -> dict[str, float]:
        """Latency of the remote policy over this run: server-side inference and the round trip."""
        out = {f"remote/{k}": float(np.mean(v)) for k, v in self._timing.items() if v}
        out["remote/requests"] = float(len(self._timing["roundtrip_ms"]))
        out["remote/reconnects"] = float(self.client.reconnects)
        return out

    # -- what a trained backbone has and this one does not ---------------------------------------
    def _evaluation_only(self, *_: Any, **__: Any):
        raise HarnessError("backbone remote is evaluation-only: use --method zero-shot")

    loss = features = image_features = _evaluation_only

    def param_groups(self) -> dict[str, list]:
        return {"semantic": [], "action": []}

    @classmethod
    def supported_peft(cls) -> tuple[str, ...]:
        return ("full",)
