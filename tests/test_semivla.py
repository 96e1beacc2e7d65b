"""SemiVLA's pieces on hand-made tensors, and the method's schedule on a tiny backbone."""

import copy

import numpy as np
import pytest
import torch
from test_backbone import SPEC, _batch
from test_methods import _student, _unlabeled
from torch import nn

from harness.api.method import OptimConfig
from harness.api.ssl import pseudo_batch, weighted_mean
from methods.fixmatch import FixMatch, FixMatchConfig
from methods.meanteacher import MeanTeacher, MeanTeacherConfig
from methods.semivla import (
    SemiVLA,
    SemiVLAConfig,
    TransitionPredictor,
    bottleneck_gate,
    bpa_update,
    distill_pass,
    r_act,
    r_temp,
    r_vl,
    token_channel_params,
    transition_error,
)
from methods.views import cat_batches

torch.manual_seed(0)


def _unl():
    return _unlabeled()


def test_reliability_terms_lie_in_unit_interval():
    g, z_all, own = torch.randn(64, 16), torch.randn(5, 16), torch.randint(0, 5, (64,))
    r = r_vl(g, z_all, own, 0.2)
    assert ((r >= 0) & (r <= 1)).all()
    # the margins of all instructions sum to 0: r_vl cannot exceed 1/2 for every instruction at once
    every = torch.stack([r_vl(g, z_all, torch.full((64,), k), 0.2) for k in range(5)], 1)
    assert torch.allclose(torch.logit(every).sum(1), torch.zeros(64), atol=1e-4)
    assert (r_vl(z_all[own], z_all, own, 0.2) > 0.5).all()  # a frame embedded at its own instruction
    # a frame alike to every instruction sits at 1/2 whatever the number of instructions
    for k in (2, 8, 32):
        z = torch.randn(1, 16).repeat(k, 1)
        assert torch.allclose(r_vl(z[:1].repeat(4, 1), z, torch.zeros(4), 0.2), torch.full((4,), 0.5))
    assert torch.allclose(
        r_vl(g, z_all[:1], torch.zeros(64), 0.2), torch.ones(64)
    )  # one instruction: nothing to contrast
    a, b = torch.rand(64, 1, 3) * 2 - 1, torch.rand(64, 1, 3) * 2 - 1
    ra = r_act(a, b, 0.5, 1.0, entropy=torch.rand(64))
    assert ((ra >= 0) & (ra <= 1)).all()
    assert torch.allclose(r_act(a, a, 0.5, 1.0), torch.ones(64))  # smooth and in bounds
    assert (r_act(a * 3, a * 3, 0.5, 1.0) == 0).any()  # out of bounds -> 0


def test_r_act_bound_is_strict_and_relative_to_the_heads_largest_action():
    from test_backbone import _model

    inside = torch.tensor([[[0.5, -0.2, 0.3]]])
    sat = torch.tensor([[[1.0, -1.0, 0.3]], [[1.0, 1.0, 1.0]]])  # a clamped head's limit
    assert torch.allclose(r_act(inside, inside, 0.5, 1.0), torch.ones(1))
    assert r_act(sat, sat, 0.5, 1.0).eq(0).all()  # on the limit: beyond the actions' 1-99% range
    assert r_act(sat, sat, 0.5, 1.2).eq(1).all()  # delta_a relative to the limit
    # the 256-bin token head's outermost bin centre (0.996) is its limit: a bound of 1 never rejected it
    m = _model()
    limit = m.action_limit
    assert limit == pytest.approx(1 - 1 / 256)
    edge = m.from_tokens(torch.tensor([[[255, 10, 128]]]))
    assert float(edge.abs().max()) == pytest.approx(limit)
    assert r_act(edge, edge, 0.5, 1.0 * limit).eq(0).all()
    assert r_act(edge, edge, 0.5, 1.0).eq(1).all()  # the raw range would keep it


def _fitted_on_many(m):
    """q01/q99 from many actions (fitted on 8, a quarter of a batch would sit on the limit)."""
    g = torch.Generator().manual_seed(7)
    low, high = torch.tensor(SPEC.action.low), torch.tensor(SPEC.action.high)
    m.student.set_action_stats((torch.rand(4000, 3, generator=g) * (high - low) + low).numpy())
    return m


def test_semivla_rejects_a_teacher_action_on_the_token_heads_limit():
    m = _fitted_on_many(_semivla(tau_r=0.0, accept_target=None, reliability="act"))
    for step in range(3):
        m.train_step(_batch(), _unl(), step)
    unl = _unl()
    b = unl["images"].shape[0]
    edge = torch.full((b, 1, 3), m.teacher.action_limit)
    real = m.teacher.predict

    def at_the_limit(batch, **kw):
        pred = real(batch, **kw)
        pred.normalized = edge
        return pred

    m.teacher.predict = at_the_limit
    assert float(m.reliability(unl, None, unl)["terms"]["act"].max()) == 0.0


def test_r_act_compares_with_the_previous_frame_and_has_no_neighbour_at_a_start():
    a_prev, a_t = torch.zeros(4, 1, 2), torch.full((4, 1, 2), 0.1)
    first = torch.tensor([False, True, True, True])
    r = r_act(a_t, a_prev, 0.5, 1.0, has_prev=first)
    assert r[0] == 1.0 and torch.allclose(r[1:], torch.exp(torch.tensor(-0.2 / 0.5)).expand(3))


def test_r_act_compares_chunks_shifted_by_one_step_with_tau_per_step():
    g = torch.Generator().manual_seed(0)
    a = torch.rand(16, 8, 3, generator=g) * 2 - 1
    continued = torch.cat([a[:, 1:], torch.rand(16, 1, 3, generator=g) * 2 - 1], 1)  # the same plan one step on
    assert torch.allclose(r_act(continued, a, 0.5, 1.0), torch.ones(16))  # the chunk at t after the one at t-1
    assert (r_act(a, a, 0.5, 1.0) < 1).all()  # unshifted, a moving plan looks jerky
    # a constant per-step offset costs the same for any chunk length
    off = torch.tensor([0.1, 0.0, 0.0])
    for h in (2, 4, 8):
        base = torch.zeros(1, h, 3)
        assert torch.allclose(r_act(base, base + off, 0.5, 1.0), torch.exp(torch.tensor([-0.1 / 0.5])))
    one = torch.zeros(1, 1, 3)
    assert torch.allclose(r_act(one, one + off, 0.5, 1.0), torch.exp(torch.tensor([-0.1 / 0.5])))


def _transitions(n, g):
    """Image features that change unpredictably, a proprio state the action moves."""
    h, s, a = torch.randn(n, 16, generator=g), torch.randn(n, 4, generator=g), torch.rand(n, 2, generator=g) * 2 - 1
    h_next = h + 0.3 * torch.randn(n, 16, generator=g)
    s_next = s + torch.cat([0.5 * a, torch.zeros(n, 2)], -1)
    return torch.cat([h, s], -1), torch.cat([h_next, s_next], -1), a


def test_transition_predictor_uses_the_action_on_held_out_transitions():
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    f = TransitionPredictor(20, 2, 4, 64)
    opt = torch.optim.Adam(f.parameters(), lr=3e-3)
    z_q = torch.zeros(256, 4)
    for _ in range(300):
        x, x_next, a = _transitions(256, g)
        loss = transition_error(x_next, f(x, a, z_q), x, (16, 4)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    x, x_next, a = _transitions(256, g)  # held out
    with torch.no_grad():
        true = transition_error(x_next, f(x, a, z_q), x, (16, 4)).mean()
        shuffled = transition_error(x_next, f(x, a[torch.randperm(256, generator=g)], z_q), x, (16, 4)).mean()
    assert shuffled > 1.5 * true, (float(true), float(shuffled))


def test_transition_error_weighs_groups_alike_and_survives_a_still_dimension():
    x = torch.zeros(8, 5)
    x_next = torch.cat([torch.randn(8, 4) * 100, torch.zeros(8, 1)], -1)  # a huge h change, a still state dim
    err = transition_error(x_next, x_next, x, (4, 1))
    assert torch.allclose(err, torch.zeros(8))
    miss = x_next.clone()
    miss[:, 4] = 1e-3
    assert torch.isfinite(transition_error(x_next, miss, x, (4, 1))).all()


def test_token_channel_gating_skips_convolutions_with_matching_channels():
    model = nn.Sequential(nn.Conv2d(3, 16, 3), nn.Linear(16, 16), nn.LayerNorm(16))
    names = token_channel_params(model, 16)
    assert names == {"1.weight", "1.bias", "2.weight", "2.bias"}
    s = {n: nn.Parameter(torch.randn_like(p)) for n, p in model.named_parameters()}
    t = {n: nn.Parameter(p.detach().clone()) for n, p in model.named_parameters()}
    before = {n: p.detach().clone() for n, p in t.items()}
    gate = torch.ones(16)
    gate[:8] = 0
    bpa_update(t, s, {"sem": list(s)}, {"sem": 1.0}, {"sem": gate}, names)
    assert torch.equal(t["1.weight"][:8], before["1.weight"][:8])  # a closed token channel
    conv = t["0.weight"] - before["0.weight"]
    assert torch.allclose(conv, 0.5 * (s["0.weight"] - before["0.weight"]))  # the conv by the gate's mean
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
    s = {
        "sem.w": nn.Parameter(torch.randn(16, 8)),
        "sem.b": nn.Parameter(torch.randn(16)),
        "act.w": nn.Parameter(torch.randn(4, 16)),
    }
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
    kw.setdefault("accept_target", None)  # the tests below set tau_r themselves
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


def _task_images(n, seed):
    """Frames that show their task: instruction 0 dark, instruction 1 bright."""
    b = _batch(n, seed)
    shade = torch.where(b["instruction"] == 1, 200, 30).to(torch.uint8)
    b["images"] = (b["images"] // 8 + shade.view(-1, 1, 1, 1, 1)).to(torch.uint8)
    b["next_images"] = b["images"].clone()
    return b


def test_r_vl_tells_the_own_instruction_from_another_with_alignment_on():
    m = SemiVLA(
        _student(),
        SemiVLAConfig(warmup_fraction=0.0, bpa_start_fraction=1.0, lambda_align=5.0, tau_r=0.0),
        OptimConfig(lr=3e-3, total_steps=60),
    )
    for step in range(60):
        unl = _task_images(16, 100 + step)
        m.train_step(
            _task_images(16, step), {k: v for k, v in unl.items() if k not in ("actions", "action_mask")}, step
        )
    test = _task_images(32, 999)
    with torch.no_grad():
        h = m._h(test["images"])
        own = m._r_vl(m.student, h, test["instruction"])
        other = m._r_vl(m.student, h, 1 - test["instruction"])
    assert (own > other).float().mean() > 0.9 and float(own.mean()) > 0.6, (float(own.mean()), float(other.mean()))


def test_h_terms_see_the_raw_frames_only():
    m = _semivla(tau_r=0.0)
    seen = []
    original = m._h

    def spy(images):
        seen.append(images.clone())
        return original(images)

    m._h = spy
    unl = _unl()
    for step in range(4):
        m.train_step(_batch(), unl, step)
    raw = torch.cat([unl["images"], unl["next_images"], _batch()["images"], _batch()["next_images"]])
    assert seen and torch.equal(seen[-1], raw)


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
    from harness.api.ssl import pseudo_batch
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


def test_distill_pass_on_accepted_frames_equals_the_full_weighted_loss_and_gradient():
    student = _student()
    lab, unl = _batch(), _unl()
    pseudo = pseudo_batch(unl, _batch(seed=9)["actions"])
    w = torch.tensor([0.0, 0.7, 0.0, 0.2, 1.0, 0.0, 0.0, 0.4])

    def grads(loss):
        student.zero_grad()
        loss.backward()
        return [p.grad.clone() for p in student.parameters() if p.grad is not None]

    keep, loss_sup, dist, loss_sd, _, kept_feats = distill_pass(student, lab, pseudo, w)
    assert keep.tolist() == [False, True, False, True, True, False, False, True] and dist.shape == (4,)
    assert kept_feats["visual_tokens"].shape[0] == 4
    fast = grads(loss_sup + loss_sd)
    per_sample, _ = student.loss_and_features(cat_batches(lab, pseudo))
    full_sd = weighted_mean(per_sample[8:], w)
    assert torch.allclose(loss_sd, full_sd, atol=1e-6) and torch.allclose(loss_sup, per_sample[:8].mean(), atol=1e-6)
    slow = grads(per_sample[:8].mean() + full_sd)
    assert len(fast) == len(slow) and all(torch.allclose(a, b, atol=1e-5) for a, b in zip(fast, slow))
    # nothing accepted: the labelled frames alone, and L_sd = 0
    keep, _, dist, loss_sd, _, _ = distill_pass(student, lab, pseudo, torch.zeros(8))
    assert not keep.any() and dist.numel() == 0 and float(loss_sd.detach()) == 0.0


def test_bpa_leaves_the_teacher_alone_on_a_step_that_accepted_nothing():
    m = _semivla(tau_r=1.01)  # r <= 1 < tau_r: nothing is ever accepted
    for step in range(10):
        before = None if m.teacher is None else copy.deepcopy(m.teacher.state_dict())
        out = m.train_step(_batch(), _unl(), step)
        if out["stage"] == 3.0:
            assert out["bpa/skipped"] == 1.0 and out["bpa/rho_sem"] == out["bpa/rho_act"] == 0.0
            assert all(torch.equal(v, before[k]) for k, v in m.teacher.state_dict().items())


def _with_rows(batch):
    rows = np.arange(len(batch["images"]))
    return {**batch, "frame": rows, "next_frame": np.roll(rows, 1)}  # the test batches' next frame is a roll


def test_h_cache_gives_the_uncached_features_encodes_each_frame_once_and_resumes():
    lab, unl = _with_rows(_batch()), _with_rows(_unl())
    rows = lab["frame"]
    cached, plain = _semivla(tau_r=0.0), _semivla(tau_r=0.0)
    plain.load_state_dict(cached.state_dict())
    encoded = []
    original = cached._h
    cached._h = lambda images: (encoded.append(len(images)), original(images))[1]
    for step in range(6):
        torch.manual_seed(step)
        a = cached.train_step(lab, unl, step)
        torch.manual_seed(step)
        b = plain.train_step(_batch(), _unl(), step)  # no rows: h of every frame, every step
        assert a.keys() == b.keys() and all(abs(a[k] - b[k]) < 1e-5 for k in a), step
    assert encoded == [32]  # o_t and o_t+1 of both batches, once, when the teacher started
    resumed = _semivla(tau_r=0.0)
    resumed.load_state_dict(cached.state_dict())

    def fail(images):
        raise AssertionError("a resumed run re-encoded frames the checkpoint carried")

    (h_resumed,) = resumed.h_cache.lookup([("u", rows, unl["images"])], fail)
    assert torch.equal(h_resumed, cached._h_step(lab, unl)[0])


def test_semivla_paper_defaults_transition_from_frames_and_late_layers_in_the_action_group():
    cfg = SemiVLAConfig()
    assert cfg.transition_inputs == "frames" and cfg.accept_target == pytest.approx(0.368)
    m = SemiVLA(_student(), cfg, OptimConfig(total_steps=10))
    assert len(m.x_groups) == 1  # F_psi sees h(o) (with the action and z_q), not the proprio state
    with_state = SemiVLA(_student(), SemiVLAConfig(transition_inputs="frames+state"), OptimConfig(total_steps=10))
    assert len(with_state.x_groups) == 2
    late = {n for n, _ in m.student.named_parameters() if n.startswith(("trunk.fusion.layers.0.", "trunk.norm."))}
    assert late and late <= set(m.groups["act"]) and not late & set(m.groups["sem"])
    assert any(n.startswith("trunk.vision.") for n in m.groups["sem"])
    assert not any(n.startswith("trunk.vision.") for n in m.groups["act"])


def test_accept_target_accepts_that_share_of_each_batch_the_most_reliable_first():
    from methods.semivla import accept_mask

    r = torch.tensor([0.9, 0.1, 0.5, 0.7, 0.2, 0.3, 0.8, 0.05])
    mask = accept_mask(r, 0.0, 0.25)
    assert mask.tolist() == [1, 0, 0, 0, 0, 0, 1, 0]
    assert accept_mask(r, 0.6, None).tolist() == [1, 0, 0, 1, 0, 0, 1, 0]
    m = _semivla(accept_target=0.25)
    for step in range(4):
        out = m.train_step(_batch(), _unl(), step)
    assert out["pseudo/train_accept_ratio"] == pytest.approx(0.25)


def test_r_act_neighbour_is_the_teachers_action_at_t_minus_1():
    m = _semivla(tau_r=0.0)
    for step in range(3):
        m.train_step(_batch(), _unl(), step)
    seen = []
    real = m.teacher.predict

    def spy(batch, **kw):
        seen.append(batch["images"])
        return real(batch, **kw)

    m.teacher.predict = spy
    unl = _unl()
    m.pseudo_actions(unl)
    assert len(seen) == 2 and torch.equal(seen[0], unl["images"]) and torch.equal(seen[1], unl["prev_images"])


def test_a_dimension_that_sits_on_the_limit_in_the_labels_is_exempt_from_the_bound():
    """A gripper's open / close is always on the head's limit: bounding it would reject every frame."""
    m = _fitted_on_many(_semivla(tau_r=0.0, reliability="act"))
    lab = _batch()
    lab["actions"][..., 2] = torch.where(torch.arange(8) % 2 == 0, 0.0, 5.0).view(8, 1)  # dim 2: its low or high
    for step in range(3):
        m.train_step(lab, _unl(), step)
    assert m.bounded_dims().tolist() == [True, True, False]
    unl = _unl()
    real = m.teacher.predict
    limit = m.teacher.action_limit

    def with_edges(batch, **kw):
        pred = real(batch, **kw)
        pred.normalized = torch.tensor([[[0.1, 0.2, limit]], [[limit, 0.2, 0.0]]]).repeat(4, 1, 1)
        pred.entropy = None  # the bound alone
        return pred

    m.teacher.predict = with_edges
    act = m.reliability(unl, None, unl)["terms"]["act"]
    assert act[0::2].eq(1).all() and act[1::2].eq(0).all()  # the gripper at its limit is kept, a torque is not
