"""An out-of-tree harness plug-in: importing the package registers what it defines.

The harness imports this module through the ``harness.plugins`` entry point (see pyproject.toml),
so ``harness list`` shows ``topk-pseudo`` under methods, ``dots`` under suites and ``dots-study``
under presets.
"""

from harness_example import dots, study, topk  # noqa: F401  (registration happens on import)
