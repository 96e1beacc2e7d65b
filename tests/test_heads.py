"""Every backbone head: the loss falls on a tiny fixed batch, predict has the right shape and bounds,
sampling is seeded."""

import pytest
import torch

from harness.api.registry import BACKBONES, load_plugins
from harness.api.specs import ActionSpec, ObsSpec, PolicySpec

load_plugins()
SPEC = PolicySpec(
    ObsSpec(("fixed",), 32, 4),
    ActionSpec(3, (-1.0, -2.0, 0.0), (1.0, 2.0, 5.0)),
    ("reach the red target", "reach the blue target"),
)
HEADS = ["openvla", "openvla-oft", "octo", "pi0", "pi0-fast", "gr00t"]


def _model(name):
    torch.manual_seed(0)
    entry = BACKBONES.get(name)
    cfg = entry.config_cls(**entry.config_cls.PROFILES["smoke"])
    return entry.cls(SPEC, cfg)


def _method(backbone, method, stage_fraction, total_steps):
    """A tiny backbone, its batch fitted into the action statistics, and ``method`` on it with every
    stage fraction set by ``stage_fraction(field)``; the unlabelled view of the batch too."""
    from harness.api.method import OptimConfig
    from harness.api.registry import METHODS

    model = _model(backbone)
    b = _batch(model)
    model.set_action_stats(b["actions"].reshape(-1, 3).numpy())
    entry = METHODS.get(method)
    cfg = entry.config_cls()
    for field in ("warmup_fraction", "bpa_start_fraction", "rampup_fraction"):
        if hasattr(cfg, field):
            setattr(cfg, field, stage_fraction(field))
    unl = {k: v for k, v in b.items() if k not in ("actions", "action_mask")}
    return model, entry.cls(model, cfg, OptimConfig(total_steps=total_steps)), b, unl


def _batch(model, n=8):
    g = torch.Generator().manual_seed(0)
    h = model.action_horizon
    low, high = torch.tensor(SPEC.action.low), torch.tensor(SPEC.action.high)
    images = torch.randint(0, 255, (n, 1, 32, 32, 3), dtype=torch.uint8, generator=g)
    state = torch.randn(n, 4, generator=g)
    return {
        "images": images,
        "next_images": images,
        "state": state,
        "next_state": state,
        "prev_images": images,
        "prev_state": state,
        "has_prev": torch.ones(n, dtype=torch.bool),
        "instruction": torch.randint(0, 2, (n,), generator=g),
        "actions": torch.rand(n, h, 3, generator=g) * (high - low) + low,
        "action_mask": torch.ones(n, h, dtype=torch.bool),
    }


@pytest.mark.parametrize("name", HEADS)
def test_loss_falls_on_a_tiny_batch(name):
    m = _model(name)
    b = _batch(m)
    m.set_action_stats(b["actions"].reshape(-1, 3).numpy())
    opt = torch.optim.Adam(m.parameters(), lr=2e-3)
    torch.manual_seed(1)
    first = sum(m.loss(b).mean().item() for _ in range(5)) / 5
    for _ in range(120):
        loss = m.loss(b).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    last = sum(m.loss(b).mean().item() for _ in range(5)) / 5
    assert last < 0.6 * first, (first, last)


@pytest.mark.parametrize("name", HEADS)
def test_predict_shapes_bounds_and_seeded_sampling(name):
    m = _model(name).eval()
    b = _batch(m)
    m.set_action_stats(b["actions"].reshape(-1, 3).numpy())
    obs = {k: b[k] for k in ("images", "state", "instruction")}
    p1 = m.predict(obs, generator=torch.Generator().manual_seed(3), with_features=True)
    p2 = m.predict(obs, generator=torch.Generator().manual_seed(3))
    assert p1.actions.shape == (8, m.action_horizon, 3)
    assert 1 <= m.execute_steps <= m.action_horizon
    low, high = torch.tensor(SPEC.action.low), torch.tensor(SPEC.action.high)
    assert ((p1.actions >= low - 1e-4) & (p1.actions <= high + 1e-4)).all()
    assert torch.equal(p1.actions, p2.actions)  # same seed, same sample
    assert p1.features["z_o"].shape == (8, 32)
    if p1.confidence is not None:
        assert ((p1.confidence > 0) & (p1.confidence <= 1)).all()
    groups = m.param_groups()
    assert sum(len(v) for v in groups.values()) == len(list(m.parameters()))


def test_dct_tokenizer_round_trip_within_documented_bound():
    from adapters.openvla import dct_matrix

    d = dct_matrix(8)
    assert torch.allclose(d @ d.T, torch.eye(8), atol=1e-5)  # orthonormal
    m = _model("pi0-fast")
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0, 1, m.action_horizon)
    acts = torch.stack([torch.sin(6 * t + p) * 0.8 for p in torch.rand(64, generator=g) * 6]).unsqueeze(-1)
    acts = acts.expand(-1, -1, 3) * torch.tensor([1.0, 2.0, 2.5]) + torch.tensor([0.0, 0.0, 2.5])
    m.set_action_stats(acts.reshape(-1, 3).numpy())
    tokens = m.encode_actions(acts)
    assert tokens.shape == (64, m.n_tokens) and tokens.min() >= 0 and tokens.max() < m.vocab
    back = m.decode_tokens(tokens)
    err = (back - m.normalizer.normalize(acts)).abs().max()
    assert err <= m.roundtrip_bound() + 1e-5, (err, m.roundtrip_bound())


def test_gr00t_reads_state_through_its_own_encoder_and_the_trunk_tokens_by_cross_attention():
    # GR00T's split: the trunk (VLM) sees no proprio; the DiT gets the state as a token of its own
    # and the VLM tokens only through cross-attention.
    m = _model("gr00t").eval()
    b = _batch(m)
    m.set_action_stats(b["actions"].reshape(-1, 3).numpy())
    for p in m.parameters():  # adaLN-Zero starts every block as the identity: perturb to see the paths
        torch.nn.init.normal_(p, std=0.2) if p.dim() > 1 else None
    x, t = torch.zeros(8, m.action_horizon, 3), torch.full((8,), 0.5)
    ctx, cond = m._cond(b)
    moved = dict(b, state=b["state"] + 1.0)
    _, cond_moved = m._cond(moved)
    assert torch.equal(cond["tokens"], cond_moved["tokens"])  # the trunk ignores the state
    assert not torch.allclose(m.velocity(x, t, cond), m.velocity(x, t, cond_moved))  # the state token does not
    other = dict(cond, tokens=cond["tokens"] + 1.0)
    assert not torch.allclose(m.velocity(x, t, cond), m.velocity(x, t, other))
    entry = BACKBONES.get("gr00t")
    blind = entry.cls(SPEC, entry.config_cls(**{**entry.config_cls.PROFILES["smoke"], "state_encoder": False}))
    _, c1 = blind._cond(b)
    _, c2 = blind._cond(moved)
    assert torch.allclose(blind.velocity(x, t, c1), blind.velocity(x, t, c2))
