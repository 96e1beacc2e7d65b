"""A trained policy back from its run: the config it logged and the weights it saved, rebuilt as the
backbone the cell evaluated (what ``harness serve`` and ``harness compare`` load)."""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.api.errors import HarnessError, UsageError
from harness.api.registry import PEFT
from harness.api.specs import PolicySpec
from harness.config import RunConfig, from_dict
from harness.experiments.build import backbone_factory, make_suite, policy_spec

ARTIFACTS = ("config.json", "policy.safetensors")


@dataclass
class TrainedPolicy:
    """A run's policy: its resolved config, the policy spec and the backbone with its weights (eval mode)."""

    cfg: RunConfig
    spec: PolicySpec
    backbone: Any
    source: str  # "run <id>" or the folder it came from


def load_policy(source: str) -> TrainedPolicy:
    """``source``: a folder holding a run's ``config.json`` and ``policy.safetensors``, or the id of a
    FINISHED run in this data directory's store."""
    path = Path(source)
    if path.is_dir():
        for name in ARTIFACTS:
            if not (path / name).is_file():
                raise UsageError(f"{path} has no {name}; a policy folder holds {' and '.join(ARTIFACTS)}")
        return build(_saved_config(path / "config.json"), path / "policy.safetensors", str(path))
    from harness.api.paths import data_dir
    from harness.tracking.store import Tracker

    tracker = Tracker(data_dir())
    try:
        run = tracker.client.get_run(source)
    except Exception:  # noqa: BLE001 - MLflow raises its own error types for an unknown id
        raise UsageError(f"{source!r} is neither a folder nor a run in {tracker.uri}") from None
    if run.info.status != "FINISHED":
        raise UsageError(f"run {source} is {run.info.status}; only a FINISHED run has a policy to load")
    tmp = Path(tempfile.mkdtemp(prefix="harness-policy-"))
    paths = {name: tracker.artifact(run, name, str(tmp)) for name in ARTIFACTS}
    return build(_saved_config(paths["config.json"]), paths["policy.safetensors"], f"run {source}")


def build(cfg: RunConfig, weights: Path, source: str) -> TrainedPolicy:
    """The configured backbone, its PEFT structure applied, with the saved weights loaded strictly."""
    from safetensors.torch import load_file

    spec = policy_spec(make_suite(cfg), cfg.data.image_size)
    backbone = backbone_factory(cfg, spec)()
    try:
        PEFT.get(cfg.peft).cls(cfg.peft_cfg).apply(backbone, None)  # the adapted structure, then its weights
        missing, unexpected = backbone.load_state_dict(load_file(str(weights)), strict=False)
    except HarnessError:
        raise
    except Exception as exc:  # noqa: BLE001 - a strategy that needs data to choose its layers, a bad file
        raise HarnessError(
            f"cannot rebuild the policy of {source} (peft {cfg.peft}): {type(exc).__name__}: {exc}"
        ) from None
    if missing or unexpected:
        raise HarnessError(
            f"{weights} does not fit backbone {cfg.backbone} with peft {cfg.peft}: "
            f"{len(missing)} missing, {len(unexpected)} unexpected tensors (e.g. {(missing or unexpected)[0]})"
        )
    return TrainedPolicy(cfg, spec, backbone.eval(), source)


def _saved_config(path: Path) -> RunConfig:
    try:
        saved = json.loads(path.read_text())["config"]
        return from_dict(saved)
    except HarnessError:
        raise
    except Exception as exc:  # noqa: BLE001 - not a harness run's config.json
        raise UsageError(f"{path} is not a harness run's config.json: {type(exc).__name__}: {exc}") from None
