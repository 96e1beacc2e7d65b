"""Trunk options: pretrained encoders (ImageNet MobileNetV2, MiniLM) and the observation window."""

import pytest
import torch
from test_heads import SPEC, _batch

from harness.api.errors import UsageError
from harness.api.registry import BACKBONES, PEFT, load_plugins

load_plugins()


def _build(name="openvla", **over):
    torch.manual_seed(0)
    entry = BACKBONES.get(name)
    cfg = entry.config_cls(**{**entry.config_cls.PROFILES["smoke"], **over})
    cfg.validate()
    m = entry.cls(SPEC, cfg)
    b = _batch(m)
    m.set_action_stats(b["actions"].reshape(-1, 3).numpy())
    return m, b


def test_mobilenet_architecture_loads_the_packaged_imagenet_weights_exactly():
    from adapters.encoders import mobilenet_v2_features, mobilenet_weights_path

    state = torch.load(mobilenet_weights_path(), map_location="cpu", weights_only=True)
    feats = mobilenet_v2_features()
    feats.load_state_dict({k.removeprefix("features."): v for k, v in state.items() if k.startswith("features.")})
    assert sum(p.numel() for p in feats.parameters()) + state["classifier.1.weight"].numel() + 1000 == 3_504_872
    with torch.no_grad():
        out = feats.eval()(torch.rand(1, 3, 64, 64))
    assert out.shape == (1, 1280, 2, 2)  # stride 32


def test_frozen_mobilenet_stays_frozen_under_full_fine_tuning_and_in_train_mode():
    m, b = _build(vision="mobilenet-v2", vision_blocks=14)
    enc = m.trunk.vision.encoder
    assert m.trunk.n_visual == 2 * 2  # 32 px at stride 16
    PEFT.get("full").cls().apply(m)
    assert not any(p.requires_grad for p in enc.parameters()) and m.trunk.vision.proj.weight.requires_grad
    assert m.num_trainable() == m.num_parameters() - sum(p.numel() for p in enc.parameters())
    before = {k: v.clone() for k, v in enc.state_dict().items()}
    m.train()
    assert all(not mod.training for mod in enc.modules() if isinstance(mod, torch.nn.BatchNorm2d))
    opt = torch.optim.Adam([p for p in m.parameters() if p.requires_grad], lr=2e-3)
    first = float(m.loss(b).mean().detach())
    for _ in range(20):
        loss = m.loss(b).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss) < first
    assert all(torch.equal(before[k], v) for k, v in enc.state_dict().items())  # weights and BN statistics


def test_minilm_embeddings_are_semantic_and_cached_per_instruction(empty_home, monkeypatch):
    import adapters.encoders as enc

    texts = ("pick up the red cube", "lift the red block", "open the left drawer")
    states, pad = enc.minilm_token_embeddings(texts)
    assert states.shape[0] == 3 and states.shape[2] == enc.MINILM_DIM and pad.shape == states.shape[:2]
    sent = torch.stack([(s[~p]).mean(0) for s, p in zip(states, pad)])
    cos = torch.nn.functional.cosine_similarity
    assert cos(sent[0], sent[1], 0) > cos(sent[0], sent[2], 0) + 0.1  # paraphrases closer than another task
    monkeypatch.setattr(enc, "_embed_with_minilm", lambda texts: pytest.fail(f"model reloaded for {texts}"))
    again, _ = enc.minilm_token_embeddings(texts[::-1])  # all three from the cache now
    assert torch.equal(again[0][~pad[2]], states[2][~pad[2]])


def test_minilm_backbone_trains_its_projector_only(empty_home):
    m, b = _build("openvla-oft", language="minilm")
    assert not any("states" in n for n, _ in m.named_parameters())  # frozen text states are buffers
    z = m.features(b)["z_q"]
    assert z.shape == (8, m.cfg.d_model)
    assert not torch.allclose(z[b["instruction"] == 0][:1], z[b["instruction"] == 1][:1])


def test_bad_encoder_names_are_one_line_errors():
    entry = BACKBONES.get("openvla")
    with pytest.raises(UsageError, match="unknown backbone.vision 'resnet'; valid: conv, mobilenet-v2"):
        entry.config_cls(vision="resnet").validate()
    with pytest.raises(UsageError, match="valid: learned, minilm"):
        entry.config_cls(language="clip").validate()
    with pytest.raises(UsageError, match="obs_window 0"):
        entry.config_cls(obs_window=0).validate()


@pytest.mark.parametrize("name", ["octo", "openvla"])
def test_observation_window_reads_the_history(name):
    m, b = _build(name, obs_window=2)
    m.eval()
    obs = {k: b[k] for k in ("images", "state", "instruction")}
    same = dict(obs, history=obs["images"].unsqueeze(1))
    other = dict(obs, history=torch.flip(obs["images"], [2]).unsqueeze(1))
    with torch.no_grad():
        z = m.features(obs)["z_o"]
        assert torch.allclose(z, m.features(same)["z_o"], atol=1e-6)  # no history = the first step's
        assert not torch.allclose(z, m.features(other)["z_o"], atol=1e-4)
    m.train()
    assert torch.isfinite(m.loss(dict(b, history=other["history"]))).all()


def test_prev_frame_shifts_the_window_back_and_uses_the_previous_state():
    from methods.views import prev_frame

    b = {
        "images": torch.full((2, 1, 4, 4, 3), 3, dtype=torch.uint8),
        "prev_images": torch.full((2, 1, 4, 4, 3), 2, dtype=torch.uint8),
        "history": torch.stack([torch.full((2, 1, 4, 4, 3), v, dtype=torch.uint8) for v in (1, 2)], 1),
        "state": torch.zeros(2, 2),
        "prev_state": torch.ones(2, 2),
    }
    p = prev_frame(b)
    assert p["images"].eq(2).all() and p["state"].eq(1).all()
    assert p["history"][:, 0].eq(1).all() and p["history"][:, 1].eq(1).all()  # the oldest frame repeated
