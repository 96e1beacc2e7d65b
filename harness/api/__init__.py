"""The contract every plug-in (backbone, method, suite, PEFT strategy) is written against, and all it
needs of the harness: the registries, the policy and task specs, the errors and the data directory.
It imports nothing else of the harness, so a plug-in depends on this sub-package alone; the rest of
``harness`` (data, training, evaluation, tracking, results, experiments, CLI) wires plug-ins together.
"""

from harness.api.errors import HarnessError, UsageError
from harness.api.paths import data_dir, sub
from harness.api.preset import Preset, PresetRow
from harness.api.registry import BACKBONES, METHODS, PEFT, PRESETS, SUITES, load_plugins
from harness.api.specs import ActionSpec, ObsSpec, PolicySpec, Task

# The base classes and helpers a plug-in subclasses or calls; they import torch (and gymnasium), so they
# load on first use: `harness list`, `server` and `import` stay quick.
_LAZY = {
    "harness.api.backbone": ("ActionNormalizer", "Backbone", "Prediction", "logical_numel"),
    "harness.api.method": ("LatentCodes", "Method", "OptimConfig", "PseudoLabels", "adamw", "probe_batch"),
    "harness.api.suite": ("ActionMap", "Expert", "Suite", "SuiteConfig", "episode_seed", "init_seed"),
    "harness.api.ssl": ("confidence_mask", "ema_update", "pseudo_batch", "sigmoid_rampup", "weighted_mean"),
}
_WHERE = {name: module for module, names in _LAZY.items() for name in names}


def __getattr__(name: str):
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'harness.api' has no attribute {name!r}")


__all__ = [
    *sorted(_WHERE),
    "BACKBONES",
    "METHODS",
    "PEFT",
    "PRESETS",
    "SUITES",
    "Preset",
    "PresetRow",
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
