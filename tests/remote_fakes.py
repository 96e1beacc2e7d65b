"""Policy servers for the remote backbone's tests, run as ``python tests/remote_fakes.py KIND PORT [RUN]``.

Every kind but ``drop*`` is openpi's own ``WebsocketPolicyServer`` around a policy: ``harness`` (a
harness run's policy, unbatched as openpi's servers are), ``slow`` (answers after 30 s), ``error``
(raises), ``shape`` (3-D actions for a 2-D suite). ``drop-once`` closes the connection instead of
answering its third request, once; ``drop-always`` answers two requests, then closes every
connection at its first request. Prints ``ready`` once it listens.
"""

from __future__ import annotations

import asyncio
import sys
import time

import numpy as np


class Constant:
    def __init__(self, dim: int = 2) -> None:
        self.dim = dim

    def infer(self, obs: dict) -> dict:
        return {"actions": np.zeros((4, self.dim), np.float32)}

    def reset(self) -> None:
        pass


class Slow(Constant):
    def infer(self, obs: dict) -> dict:
        time.sleep(30)
        return super().infer(obs)


class Failing(Constant):
    def infer(self, obs: dict) -> dict:
        raise ValueError("boom: the policy failed on purpose")


META = {"name": "fake", "action_dim": 2, "action_horizon": 4, "image_size": 32}


def openpi_server(kind: str, port: int, run: str | None) -> None:
    from openpi_server.websocket_policy_server import WebsocketPolicyServer

    if kind == "harness":
        from harness.api.registry import load_plugins
        from harness.serving.policy import ServedPolicy

        load_plugins()
        policy = ServedPolicy.load(run)
        meta = {**policy.metadata(), "batched": False, "name": "openpi-server-harness"}
    else:
        policy = {"slow": Slow(), "error": Failing(), "shape": Constant(3), "constant": Constant()}[kind]
        meta = {**META, "action_dim": None} if kind == "shape" else META
    server = WebsocketPolicyServer(policy, host="127.0.0.1", port=port, metadata=meta)
    print("ready", flush=True)
    server.serve_forever()


def dropping_server(kind: str, port: int) -> None:
    from openpi_client import msgpack_numpy
    from websockets.asyncio.server import serve

    state = {"answered": 0, "dropped": 0}

    async def handler(ws) -> None:
        packer = msgpack_numpy.Packer()
        await ws.send(packer.pack(META))
        async for _ in ws:
            drop = (kind == "drop-once" and state["answered"] == 2 and not state["dropped"]) or (
                kind == "drop-always" and state["answered"] >= 2
            )
            if drop:
                state["dropped"] += 1
                await ws.close()
                return
            state["answered"] += 1
            await ws.send(packer.pack({"actions": np.zeros((4, 2), np.float32)}))

    async def main() -> None:
        async with serve(handler, "127.0.0.1", port, compression=None, max_size=None):
            print("ready", flush=True)
            await asyncio.Future()

    asyncio.run(main())


if __name__ == "__main__":
    kind, port = sys.argv[1], int(sys.argv[2])
    if kind.startswith("drop"):
        dropping_server(kind, port)
    else:
        openpi_server(kind, port, sys.argv[3] if len(sys.argv) > 3 else None)
