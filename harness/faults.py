"""Fault injection for the tests and `harness check-plugin`: a process sends itself SIGINT at a named
point, so "interrupt, then --resume" is tested at a known place instead of racing a fast process with a
signal sent from outside (which, on a loaded machine, lands before the first checkpoint or after the
end). Unset in every normal run, where it costs one environment lookup."""

from __future__ import annotations

import os
import signal
import time

POINTS = ("step", "round")  # a training loop's step (metrics logged, checkpoint written), a comparison's round


SIGNALS = {"INT": signal.SIGINT, "TERM": signal.SIGTERM}  # Ctrl-C; a kill from outside (a scheduler)


def interrupt_at(point: str, count: int) -> None:
    """A signal to this process, through the real signal path, when ``HARNESS_INTERRUPT_AFTER_<POINT>``
    is ``count``: after step ``count`` of the first training loop that reaches it, or after round
    ``count`` of a sequential comparison. ``HARNESS_INTERRUPT_SIGNAL`` picks it: INT (default) or TERM."""
    want = os.environ.get(f"HARNESS_INTERRUPT_AFTER_{point.upper()}")
    if want and int(want) == count:
        os.kill(os.getpid(), SIGNALS[os.environ.get("HARNESS_INTERRUPT_SIGNAL", "INT")])


def pause_at(point: str, count: int) -> None:
    """Sleep ``HARNESS_PAUSE_SECONDS`` (default 30) when ``HARNESS_PAUSE_AFTER_<POINT>`` is ``count``:
    a window in which a test kills this process (or its parent) from outside at a known place.

    With ``HARNESS_PAUSE_ONCE`` set to a file path, only the first process to get there pauses: it
    creates the file and writes its pid (the test's victim); the others, and a retry, go on at once."""
    want = os.environ.get(f"HARNESS_PAUSE_AFTER_{point.upper()}")
    if not want or int(want) != count:
        return
    once = os.environ.get("HARNESS_PAUSE_ONCE")
    if once:
        try:
            fd = os.open(once, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
    time.sleep(float(os.environ.get("HARNESS_PAUSE_SECONDS", "30")))
