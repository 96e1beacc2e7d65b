"""SemiVLA's pieces on hand-made tensors, and the method's schedule on a tiny backbone."""
import copy

import pytest
import torch
from torch import nn

from methods.base import OptimConfig
from methods.fixmatch import FixMatch, FixMatchConfig
from methods.meanteacher import MeanTeacher, MeanTeacherConfig
from methods.semivla import (SemiVLA, SemiVLAConfig, bottleneck_gate, bpa_update, r_act, r_temp, r_vl,
                             transition_error)
from test_backbone import _batch
from test_methods import _student, _unlabeled

torch.manual_seed(0)


def _unl():
    return _unlabeled()


def test_reliability_terms_lie_in_unit_interval():
    z_q, z_o = torch.randn(64, 16), torch.randn(64, 16)
    for r in (r_vl(z_q, z_o, 0.2), r_vl(z_q, z_q, 0.2)):
        assert ((r >= 0) & (r <= 1)).all()
    assert (r_vl(z_q, z_q, 0.2) > r_vl(z_q, -z_q, 0.2)).all()
    a, b = torch.rand(64, 1, 3) * 2 - 1, torch.rand(64, 1, 3) * 2 - 1
    ra = r_act(a, b, 0.5, 1.0, entropy=torch.rand(64))
    assert ((ra >= 0) & (ra <= 1)).all()
    assert torch.allclose(r_act(a, a, 0.5, 1.0), torch.ones(64))  # smooth and in bounds
    assert (r_act(a * 3, a * 3, 0.5, 1.0) == 0).any()  # out of bounds -> 0
    h, h2 = torch.randn(64, 8), torch.randn(64, 8)
    err = transition_error(h2, h2 + 0.1 * torch.randn(64, 8), h)
    rt = r_temp(err, 1.0)
    assert ((rt > 0) & (rt <= 1)).all()
    assert r_temp(transition_error(h2, h2, h), 1.0).eq(1).all()
    r_ib, gate = bottleneck_gate(torch.randn(4, 10, 16), torch.randn(4, 10, 16), 1.0)
    assert ((r_ib > 0) & (r_ib <= 1)).all() and ((gate >= 0) & (gate <= 1)).all() and gate.shape == (16,)
    same_ib, same_gate = bottleneck_gate(torch.ones(4, 10, 16).cumsum(1), torch.ones(4, 10, 16).cumsum(1), 1.0)
    assert torch.allclose(same_ib, torch.ones(4)) and torch.allclose(same_gate, torch.ones(16))


def _params():
    torch.manual_seed(1)
    s = {"sem.w": nn.Parameter(torch.randn(16, 8)), "sem.b": nn.Parameter(torch.randn(16)),
         "act.w": nn.Parameter(torch.randn(4, 16))}
    t = {k: nn.Parameter(torch.randn_like(v)) for k, v in s.items()}
    return s, t, {"sem": ["sem.w", "sem.b"], "act": ["act.w"]}


def test_bpa_rho_zero_keeps_teacher_and_ones_gate_rho_one_copies_student():
    s, t, groups = _params()
    before = {k: v.detach().clone() for k, v in t.items()}
    bpa_update(t, s, groups, {"sem": 0.0, "act": 0.0}, {"sem": torch.rand(16), "act": 0.7})
    assert all(torch.equal(t[k], before[k]) for k in t)
    bpa_update(t, s, groups, {"sem": 1.0, "act": 1.0}, {"sem": torch.ones(16), "act": 1.0})
    assert all(torch.allclose(t[k], s[k]) for k in t)


def test_bpa_gate_blocks_closed_channels():
    s, t, groups = _params()
    before = t["sem.w"].detach().clone()
    gate = torch.ones(16)
    gate[:8] = 0
    bpa_update(t, s, groups, {"sem": 1.0, "act": 0.0}, {"sem": gate, "act": 1.0})
    assert torch.equal(t["sem.w"][:8], before[:8]) and torch.allclose(t["sem.w"][8:], s["sem.w"][8:])


def _semivla(**kw):
    cfg = SemiVLAConfig(warmup_fraction=0.2, bpa_start_fraction=0.5, **kw)
    return SemiVLA(_student(), cfg, OptimConfig(lr=1e-3, total_steps=10))


def test_semivla_stages_teacher_gets_no_gradient_and_mask_follows_tau():
    m = _semivla(tau_r=0.0)
    stages = []
    for step in range(10):
        teacher_before = None if m.teacher is None else copy.deepcopy(m.teacher.state_dict())
        out = m.train_step(_batch(), _unl(), step)
        stages.append(out["stage"])
        if m.teacher is not None:
            assert all(p.grad is None and not p.requires_grad for p in m.teacher.parameters())
        if out["stage"] == 2.0 and teacher_before is not None:
            assert all(torch.equal(v, teacher_before[k]) for k, v in m.teacher.state_dict().items())
    assert stages == [1.0, 1.0, 2.0, 2.0, 2.0, 3.0, 3.0, 3.0, 3.0, 3.0]
    assert out["pseudo/train_accept_ratio"] == 1.0  # tau_r = 0 keeps everything
    for k in ("reliability/vl", "reliability/act", "reliability/temp", "bpa/rho_sem", "bpa/rho_act", "bpa/deviation"):
        assert k in out and 0.0 <= out[k] < float("inf"), k
    assert out["bpa/deviation"] == pytest.approx(out["bpa/distance"] / (1 + out["bpa/distance"]))
    assert out["bpa/deviation"] < 1.0
    # the teacher moved in stage 3 (BPA), but not to the student
    diff = [float((a - b.detach()).abs().max()) for a, b in zip(m.teacher.parameters(), m.student.parameters())]
    assert max(diff) > 0
    strict = _semivla(tau_r=1.01)
    for step in range(4):
        out = strict.train_step(_batch(), _unl(), step)
    assert out["pseudo/train_accept_ratio"] == 0.0
    labels = strict.pseudo_actions(_unl())
    assert labels.actions.shape == (8, 3) and not labels.accepted.any()


@pytest.mark.parametrize("update", ["frozen", "ema", "reliability-ema", "bpa"])
def test_semivla_teacher_update_variants(update):
    m = _semivla(teacher_update=update, reliability="confidence,vl", tau_r=0.0)
    for step in range(6):
        m.train_step(_batch(), _unl(), step)
    moved = any(not torch.equal(a, b) for a, b in zip(m.teacher.parameters(), m.h_model.parameters()))
    assert moved == (update != "frozen")


def test_semivla_policy_has_no_extra_inference_parameters():
    m = _semivla()
    for step in range(6):
        m.train_step(_batch(), _unl(), step)
    assert m.policy() is m.student
    assert m.policy().num_parameters() == _student().num_parameters()


def test_semivla_state_round_trip():
    m = _semivla()
    for step in range(6):
        m.train_step(_batch(), _unl(), step)
    other = _semivla()
    other.load_state_dict(copy.deepcopy(m.state_dict()))
    a = m.train_step(_batch(), _unl(), 6)
    b = other.train_step(_batch(), _unl(), 6)
    assert a == b


def test_fixmatch_drops_everything_below_threshold():
    m = FixMatch(_student(), FixMatchConfig(threshold=1.01, warmup_fraction=0.0), OptimConfig(total_steps=3))
    out = m.train_step(_batch(), _unl(), 0)
    assert out["accept_ratio"] == 0.0 and out["loss_unsup"] == 0.0
    m = FixMatch(_student(), FixMatchConfig(threshold=0.0, warmup_fraction=0.0), OptimConfig(total_steps=3))
    out = m.train_step(_batch(), _unl(), 0)
    assert out["accept_ratio"] == 1.0 and out["loss_unsup"] > 0


def test_meanteacher_unlabelled_loss_has_gradient_and_teacher_is_ema():
    m = MeanTeacher(_student(), MeanTeacherConfig(rampup_fraction=0.0, ema_decay=0.5), OptimConfig(total_steps=3))
    from methods.ssl import pseudo_batch
    from methods.views import weak_view, with_images

    u = _unl()
    target = m.teacher.predict(with_images(u, weak_view(u["images"], m.cfg, m.generator))).actions
    m.student.zero_grad()
    m.student.loss(pseudo_batch(with_images(u, weak_view(u["images"], m.cfg, m.generator)), target)).mean().backward()
    assert sum(float(p.grad.abs().sum()) for p in m.student.parameters() if p.grad is not None) > 0
    t0 = [p.detach().clone() for p in m.teacher.parameters()]
    m.train_step(_batch(), u, 0)
    for t_before, t_after, s in zip(t0, m.teacher.parameters(), m.student.parameters()):
        assert torch.allclose(t_after, 0.5 * t_before + 0.5 * s.detach(), atol=1e-6)
