"""Every method trains on every backbone kind (token, chunk regression, diffusion, flow) for a few
steps through all its stages, on tiny hand-made batches (the simulator cells are in test_cell)."""
import math

import pytest
import torch

from harness.registry import BACKBONES, METHODS, load_plugins
from methods.base import OptimConfig
from test_heads import SPEC, _batch, _model

load_plugins()


@pytest.mark.parametrize("backbone", ["openvla", "openvla-oft", "octo", "pi0", "pi0-fast", "gr00t"])
@pytest.mark.parametrize("method", [e.name for e in METHODS if e.cls.trains])
def test_method_trains_on_backbone(method, backbone):
    model = _model(backbone)
    b = _batch(model)
    model.set_action_stats(b["actions"].reshape(-1, 3).numpy())
    entry = METHODS.get(method)
    cfg = entry.config_cls()
    for field in ("warmup_fraction", "bpa_start_fraction", "rampup_fraction"):
        if hasattr(cfg, field):
            setattr(cfg, field, 0.25 if field != "bpa_start_fraction" else 0.5)
    m = entry.cls(model, cfg, OptimConfig(total_steps=6))
    unl = {k: v for k, v in b.items() if k not in ("actions", "action_mask")}
    for step in range(6):
        out = m.train_step(b, unl if m.uses_unlabeled else None, step)
        assert all(math.isfinite(v) for v in out.values()), out
    labels = m.pseudo_actions(unl)
    if labels is not None:
        assert labels.actions.shape == (8, 3) and labels.accepted.shape == (8,)
    assert m.policy().num_parameters() == _model(backbone).num_parameters()
