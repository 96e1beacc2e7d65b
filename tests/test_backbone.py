import numpy as np
import torch

from adapters.openvla import OpenVLABackbone, OpenVLAConfig
from harness.api.specs import ActionSpec, ObsSpec, PolicySpec

SPEC = PolicySpec(
    ObsSpec(("fixed",), 32, 4),
    ActionSpec(3, (-1.0, -2.0, 0.0), (1.0, 2.0, 5.0)),
    ("reach the red target", "reach the blue target"),
)


def _model(**kw):
    torch.manual_seed(0)
    cfg = OpenVLAConfig(d_model=32, n_heads=2, fusion_layers=1, vision_channels=(8, 16), **kw)
    return OpenVLABackbone(SPEC, cfg)


def _batch(n=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    images = torch.randint(0, 255, (n, 1, 32, 32, 3), dtype=torch.uint8, generator=g)
    state = torch.randn(n, 4, generator=g)
    return {
        "images": images,
        "next_images": torch.roll(images, 1, 0),
        "state": state,
        "next_state": torch.roll(state, 1, 0),
        "prev_images": torch.roll(images, -1, 0),
        "prev_state": torch.roll(state, -1, 0),
        "has_prev": torch.arange(n) > 0,
        "instruction": torch.randint(0, 2, (n,), generator=g),
        "actions": (torch.rand(n, 1, 3, generator=g) * torch.tensor([2.0, 4.0, 5.0]) + torch.tensor([-1.0, -2.0, 0.0])),
        "action_mask": torch.ones(n, 1, dtype=torch.bool),
    }


def test_normalisation_uses_q01_q99_and_tokens_round_trip():
    m = _model()
    acts = np.random.default_rng(0).uniform([-1, -2, 0], [1, 2, 5], size=(1000, 3)).astype(np.float32)
    m.set_action_stats(acts)
    assert torch.allclose(m.normalizer.q01, torch.tensor(np.quantile(acts, 0.01, axis=0), dtype=torch.float32))
    a = torch.tensor(acts[:50])
    tokens = m.to_tokens(a)
    assert tokens.min() >= 0 and tokens.max() <= 255
    back = m.normalizer.unnormalize(m.from_tokens(tokens))
    width = (m.normalizer.q99 - m.normalizer.q01) / 256
    inside = (a >= m.normalizer.q01) & (a <= m.normalizer.q99)
    assert ((back - a).abs() <= width * 0.51 + 1e-6)[inside].all()


def test_loss_decreases_when_overfitting_and_predict_recovers_actions():
    m = _model()
    b = _batch()
    m.set_action_stats(b["actions"][:, 0].numpy())
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    first = m.loss(b).mean().item()
    for _ in range(150):
        loss = m.loss(b).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < first * 0.2
    pred = m.predict(b)
    assert pred.actions.shape == (8, 1, 3) and pred.confidence.shape == (8,)
    assert (pred.confidence > 0.5).all()
    width = (m.normalizer.q99 - m.normalizer.q01) / 256
    assert ((pred.actions[:, 0] - b["actions"][:, 0]).abs() <= width + 0.05).float().mean() > 0.8


def test_predict_respects_bounds_and_features_and_groups():
    m = _model()
    m.set_action_stats(_batch()["actions"][:, 0].numpy())
    pred = m.predict(_batch(seed=1), sample=True, generator=torch.Generator().manual_seed(0))
    low, high = torch.tensor(SPEC.action.low), torch.tensor(SPEC.action.high)
    assert ((pred.actions >= low - 1e-5) & (pred.actions <= high + 1e-5)).all()
    f = m.features(_batch())
    assert f["z_q"].shape == (8, 32) and f["z_o"].shape == (8, 32) and f["visual_tokens"].shape[0] == 8
    groups = m.param_groups()
    ids = [id(p) for g in groups.values() for p in g]
    assert len(ids) == len(set(ids)) == len(list(m.parameters()))
    assert m.num_trainable() == sum(p.numel() for p in m.parameters())


def test_instruction_changes_prediction_inputs():
    m = _model()
    b = _batch()
    b2 = dict(b, instruction=1 - b["instruction"])
    assert not torch.allclose(m.features(b)["z_q"], m.features(b2)["z_q"])


def test_without_proprio_the_state_does_not_reach_the_policy():
    b = _batch()
    other = dict(b, state=b["state"] + 3.0)
    blind = _model(proprio=False).eval()
    with torch.no_grad():
        assert torch.equal(blind.loss(b), blind.loss(other))
        seeing = _model().eval()
        assert not torch.equal(seeing.loss(b), seeing.loss(other))
