"""Many cells started at once on one data directory, or against one `harness server`: how many
end FINISHED, how many are lost, and how many seeds the leaderboard counts.

Every cell is a `harness run --profile smoke` of the same configuration with its own seed, started
at the same moment as the others; with a fresh data directory they race to create the MLflow
store, the experiment, the demo cache and the pretrained checkpoint.

Run: .venv/bin/python benchmarks/concurrent_cells.py --cells 8 [--server] [--home DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# Small cells: the point is the start-up race, not the training.
CELL = [
    "--profile",
    "smoke",
    "--set",
    "train.steps=4",
    "--set",
    "eval.episodes_per_task=1",
    "--set",
    "data.tasks=upper-right-close",
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_server(env: dict[str, str], log: Path, timeout: float = 120.0) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "harness.cli", "server", "--port", str(port)],
        cwd=REPO,
        env=env,
        stdout=open(log, "w"),
        stderr=subprocess.STDOUT,
    )
    uri, deadline = f"http://127.0.0.1:{port}", time.time() + timeout
    while time.time() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"harness server exited with {proc.returncode}: {log.read_text()[-2000:]}")
        try:
            with urllib.request.urlopen(f"{uri}/health", timeout=2) as r:
                if r.status == 200:
                    return proc, uri
        except OSError:
            time.sleep(0.5)
    proc.kill()
    raise RuntimeError(f"harness server did not answer on {uri} within {timeout:.0f} s")


def run(cells: int, home: Path, server: bool = False, timeout: float = 900.0) -> dict[str, float]:
    """Start ``cells`` smoke cells at once on ``home``; count how they ended."""
    home.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, HARNESS_HOME=str(home))
    env.pop("MLFLOW_TRACKING_URI", None)
    srv = None
    if server:
        srv, uri = _start_server(env, home / "server.log")
        env["MLFLOW_TRACKING_URI"] = uri
    try:
        t0 = time.time()
        procs = [
            subprocess.Popen(
                [sys.executable, "-m", "harness.cli", "run", *CELL, "--seed", str(i)],
                cwd=REPO,
                env=env,
                stdout=open(home / f"cell{i}.log", "w"),
                stderr=subprocess.STDOUT,
            )
            for i in range(cells)
        ]
        codes = [p.wait(timeout=timeout) for p in procs]
        wall = time.time() - t0
        from unittest import mock

        from harness.results import model
        from harness.results.leaderboard import collect
        from harness.tracking.store import Tracker

        with mock.patch.dict(os.environ):  # the cells' store (a server's, when one ran), for this read only
            os.environ.pop("MLFLOW_TRACKING_URI", None)
            os.environ.update({k: env[k] for k in ("MLFLOW_TRACKING_URI",) if k in env})
            tracker = Tracker(home)
            runs = tracker.search()
            finished = [r for r in runs if r.info.status == "FINISHED"]
            rows = collect(model.collect(tracker))
    finally:
        if srv is not None:
            srv.terminate()
            srv.wait(timeout=30)
    failed_logs = {i: (home / f"cell{i}.log").read_text()[-1500:] for i, c in enumerate(codes) if c != 0}
    return {
        "cells": cells,
        "exit_ok": sum(c == 0 for c in codes),
        "finished": len(finished),
        "lost": cells - len(finished),
        "leaderboard_rows": len(rows),
        "seeds_counted": max((len(r.seeds) for r in rows), default=0),
        "wall_s": round(wall, 1),
        "failed_logs": failed_logs,
    }


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--cells", type=int, default=8)
    p.add_argument("--server", action="store_true", help="against a fresh `harness server` instead of the sqlite file")
    p.add_argument("--home", type=Path, help="data directory (default: a fresh temporary one)")
    a = p.parse_args()
    home = a.home or Path(tempfile.mkdtemp(prefix="concurrent-cells-"))
    result = run(a.cells, home, server=a.server)
    logs = result.pop("failed_logs")
    print(json.dumps(result))
    for i, text in logs.items():
        print(f"--- cell {i} failed:\n{text}", file=sys.stderr)
    sys.exit(0 if result["lost"] == 0 else 1)
