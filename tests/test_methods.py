import copy

import numpy as np
import torch
from test_backbone import SPEC, _batch

from adapters.openvla import OpenVLABackbone, OpenVLAConfig
from harness.api.method import OptimConfig
from methods.pseudoaction import PseudoAction, PseudoActionConfig
from methods.supervised import Supervised


def _student():
    torch.manual_seed(0)
    m = OpenVLABackbone(SPEC, OpenVLAConfig(d_model=32, n_heads=2, fusion_layers=1, vision_channels=(8, 16)))
    m.set_action_stats(_batch()["actions"][:, 0].numpy())
    return m


def _unlabeled():
    b = _batch(seed=5)
    return {k: v for k, v in b.items() if k not in ("actions", "action_mask")}


def test_supervised_ignores_unlabeled_and_learns():
    method = Supervised(_student(), Supervised.Config(), OptimConfig(lr=3e-3, total_steps=60))
    losses = [method.train_step(_batch(), None, s)["loss"] for s in range(60)]
    assert losses[-1] < losses[0] * 0.5


def test_pseudoaction_teacher_frozen_after_warmup_and_unlabeled_loss_moves_student():
    method = PseudoAction(_student(), PseudoActionConfig(warmup_fraction=0.5), OptimConfig(lr=1e-3, total_steps=10))
    for s in range(5):
        out = method.train_step(_batch(), _unlabeled(), s)
        assert "loss_unsup" not in out and method.teacher is None
    out = method.train_step(_batch(), _unlabeled(), 5)
    assert out["loss_unsup"] > 0 and out["accept_ratio"] == 1.0
    teacher_before = copy.deepcopy(method.teacher.state_dict())
    student_before = copy.deepcopy(method.student.state_dict())
    for s in range(6, 10):
        method.train_step(_batch(), _unlabeled(), s)
    for k, v in method.teacher.state_dict().items():
        assert torch.equal(v, teacher_before[k])  # the fixed teacher never changes
    assert any(not torch.equal(v, student_before[k]) for k, v in method.student.state_dict().items())
    assert all(not p.requires_grad for p in method.teacher.parameters())
    # the unlabelled term has a gradient on the student
    method.student.zero_grad()
    pseudo = method.teacher.predict(_unlabeled()).actions
    ub = dict(_unlabeled(), actions=pseudo, action_mask=torch.ones(8, 1, dtype=torch.bool))
    method.student.loss(ub).mean().backward()
    assert sum(float(p.grad.abs().sum()) for p in method.student.parameters() if p.grad is not None) > 0


def test_method_state_round_trip_includes_teacher():
    method = PseudoAction(_student(), PseudoActionConfig(warmup_fraction=0.0), OptimConfig(total_steps=4))
    method.train_step(_batch(), _unlabeled(), 0)
    state = method.state_dict()
    other = PseudoAction(_student(), PseudoActionConfig(warmup_fraction=0.0), OptimConfig(total_steps=4))
    other.load_state_dict(state)
    assert other.teacher is not None
    u = _unlabeled()
    assert torch.equal(other.pseudo_actions(u).actions, method.pseudo_actions(u).actions)
    assert np.isfinite(other.train_step(_batch(), u, 1)["loss"])


def test_learning_rate_schedule_warms_up_decays_and_resumes():
    o = OptimConfig(lr=1.0, total_steps=10, schedule="cosine", warmup_steps=2)
    f = [o.lr_factor(u) for u in range(10)]
    assert f[:2] == [0.5, 1.0] and f[2] == 1.0
    assert all(a > b for a, b in zip(f[2:], f[3:])) and f[-1] < 0.05
    assert OptimConfig(total_steps=10).lr_factor(7) == 1.0  # constant by default
    method = Supervised(_student(), Supervised.Config(), OptimConfig(lr=1e-3, total_steps=10, schedule="cosine"))
    for s in range(4):
        method.train_step(_batch(), None, s)
    assert method.optimizer.param_groups[0]["lr"] == 1e-3 * method.optim_cfg.lr_factor(3)
    other = Supervised(_student(), Supervised.Config(), OptimConfig(lr=1e-3, total_steps=10, schedule="cosine"))
    other.load_state_dict(method.state_dict())
    assert other.updates == 4


def test_a_module_added_after_super_init_is_optimised():
    from harness.api.method import Method

    class WithHead(Method):
        uses_unlabeled = False

        def __init__(self, student, cfg, optim):
            super().__init__(student, cfg, optim)
            self.extra = torch.nn.Linear(2, 1)  # after the base class: the optimiser must still see it

        def trainable_parameters(self):
            return [*super().trainable_parameters(), *self.extra.parameters()]

        def train_step(self, labeled, unlabeled, step):
            loss = self.student.loss(labeled).mean() + self.extra(torch.ones(1, 2)).pow(2).sum()
            return {"loss": float(loss), "grad_norm": self.optimize(loss)}

    m = WithHead(_student(), None, OptimConfig(lr=1e-2, total_steps=2))
    before = m.extra.weight.detach().clone()
    m.train_step(_batch(), None, 0)
    assert not torch.equal(before, m.extra.weight)
