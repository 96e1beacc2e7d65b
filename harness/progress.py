"""Progress bars (tqdm) that stay quiet when output is not a terminal, e.g. in CI logs."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

from tqdm.auto import tqdm


@contextmanager
def progress(total: int, desc: str) -> Iterator[tqdm]:
    """A tqdm bar; when stderr is not a TTY it prints a few lines instead of redrawing."""
    interactive = sys.stderr.isatty()
    bar = tqdm(
        total=total,
        desc=desc,
        dynamic_ncols=True,
        leave=True,
        mininterval=0.5 if interactive else 15.0,
        file=sys.stderr,
    )
    try:
        yield bar
    finally:
        bar.close()
