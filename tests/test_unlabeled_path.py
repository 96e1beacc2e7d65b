"""At the smoke profile every semi-supervised method's unlabelled path must change the trained policy.

Each method trains from the same initial weights on the same labelled batches as ``supervised``
(same seed, the smoke profile's steps and method config); a method whose unlabelled path did
nothing at that size (a warm-up that never ends, a mask that keeps nothing, a loss with no
gradient) would end with supervised's weights, and the smoke matrix could not tell them apart.
A second run of the same method with no unlabelled batches shows the difference comes from the
unlabelled data, not from the method's own labelled-side changes.
"""

import numpy as np
import pytest
import torch

from harness.api.method import OptimConfig
from harness.api.registry import BACKBONES, METHODS, load_plugins
from harness.api.specs import ActionSpec, ObsSpec, PolicySpec
from harness.config import resolve
from harness.data.demos import Trajectory
from harness.data.protocol import BatchSampler, LabeledDataset, UnlabeledDataset, split

load_plugins()
SPEC = PolicySpec(
    ObsSpec(("fixed",), 32, 4),
    ActionSpec(2, (-1.0, -1.0), (1.0, 1.0)),
    ("reach the red target", "reach the blue target"),
)
TINY = {
    "backbone.d_model": "32",
    "backbone.n_heads": "2",
    "backbone.fusion_layers": "1",
    "backbone.vision_channels": "8,16",
}
SEMI = sorted(e.name for e in METHODS if e.cls.uses_unlabeled)


def _trajs(n_per_task=4, length=12):
    rng = np.random.default_rng(0)
    out = []
    for k, instr in enumerate(SPEC.instructions):
        for i in range(n_per_task):
            # A smooth drift in the image and a matching action: something learnable.
            base = rng.integers(0, 255, (1, 32, 32, 3))
            images = np.clip(base + np.arange(length)[:, None, None, None] * (3 + k), 0, 255).astype(np.uint8)
            state = rng.normal(size=(length, 4)).astype(np.float32)
            actions = np.tanh(state[:, :2] + (k - 0.5)).astype(np.float32)
            out.append(Trajectory(f"t{k}", instr, {"fixed": images}, state, actions, i, i))
    return out


def _train(method_name: str, with_unlabeled: bool) -> dict[str, torch.Tensor]:
    # The smoke profile's steps and method settings, on a backbone small enough for a unit test.
    cfg = resolve(profile="smoke", flags={"method.name": method_name}, overrides=TINY)
    parts = split(_trajs(), seed=cfg.seed, label_ratio=cfg.data.label_ratio)
    torch.manual_seed(cfg.seed)
    backbone = BACKBONES.get(cfg.backbone).cls(SPEC, cfg.backbone_cfg)
    backbone.set_action_stats(np.concatenate([tr.actions for tr in parts.labeled]))
    cams = SPEC.obs.cameras
    lab = BatchSampler(
        LabeledDataset(parts.labeled, SPEC.instructions, cams, backbone.action_horizon), cfg.train.batch_size, seed=1
    )
    unl = BatchSampler(
        UnlabeledDataset(parts.unlabeled, SPEC.instructions, cams, backbone.action_horizon),
        cfg.train.unlabeled_batch_size,
        seed=2,
    )
    t = cfg.train
    method = METHODS.get(method_name).cls(
        backbone, cfg.method_cfg, OptimConfig(t.lr, t.weight_decay, t.grad_clip, t.steps, cfg.seed)
    )
    for step in range(t.steps):
        method.train_step(lab.next(), unl.next() if with_unlabeled and method.uses_unlabeled else None, step)
    return {k: v.detach().clone() for k, v in method.policy().state_dict().items()}


def _distance(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    return max(float((a[k].float() - b[k].float()).abs().max()) for k in a if a[k].is_floating_point())


@pytest.fixture(scope="module")
def supervised_weights():
    return _train("supervised", True)


def test_every_semi_supervised_method_is_checked():
    assert {"pseudoaction", "meanteacher", "fixmatch", "semivla", "idm-pseudo", "lam-pseudo", "lara-align"} <= set(SEMI)


@pytest.mark.parametrize("name", SEMI)
def test_unlabeled_path_changes_the_trained_policy_at_smoke_size(name, supervised_weights):
    with_u = _train(name, True)
    without_u = _train(name, False)
    assert _distance(with_u, supervised_weights) > 1e-5, f"{name} ends with supervised's weights"
    assert _distance(with_u, without_u) > 1e-5, f"{name}'s unlabelled batches change nothing"
