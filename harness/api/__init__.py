"""The contract every plug-in (backbone, method, suite, PEFT strategy) is written against, and all it
needs of the harness: the registries, the policy and task specs, the errors and the data directory.
It imports nothing else of the harness, so a plug-in depends on this sub-package alone; the rest of
``harness`` (data, training, evaluation, tracking, results, experiments, CLI) wires plug-ins together.
"""

from harness.api.errors import HarnessError, UsageError
from harness.api.paths import data_dir, sub
from harness.api.registry import BACKBONES, METHODS, PEFT, SUITES, load_plugins
from harness.api.specs import ActionSpec, ObsSpec, PolicySpec, Task

__all__ = [
    "BACKBONES",
    "METHODS",
    "PEFT",
    "SUITES",
    "ActionSpec",
    "HarnessError",
    "ObsSpec",
    "PolicySpec",
    "Task",
    "UsageError",
    "data_dir",
    "load_plugins",
    "sub",
]
