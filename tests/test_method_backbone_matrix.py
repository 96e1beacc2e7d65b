"""Every method trains on every backbone kind (token, chunk regression, diffusion, flow) for a few
steps through all its stages, on tiny hand-made batches (the simulator cells are in test_cell)."""

import math

import pytest
from test_heads import _method, _model

from harness.api.registry import METHODS, load_plugins

load_plugins()


@pytest.mark.parametrize("backbone", ["openvla", "openvla-oft", "octo", "pi0", "pi0-fast", "gr00t"])
@pytest.mark.parametrize("method", [e.name for e in METHODS if e.cls.trains])
def test_method_trains_on_backbone(method, backbone):
    model, m, b, unl = _method(backbone, method, lambda f: 0.25 if f != "bpa_start_fraction" else 0.5, 6)
    for step in range(6):
        out = m.train_step(b, unl if m.uses_unlabeled else None, step)
        assert all(math.isfinite(v) for v in out.values()), out
    labels = m.pseudo_actions(unl)
    if labels is not None:
        assert labels.actions.shape == (8, 3) and labels.accepted.shape == (8,)
    assert m.policy().num_parameters() == _model(backbone).num_parameters()
