"""PEFT strategies: trainable counts as claimed, LoRA really changes outputs in eval, merge exact."""

import pytest
import torch
from test_heads import _batch, _model

from harness.api.registry import PEFT, load_plugins

load_plugins()


def _apply(name, backbone="openvla", **cfg):
    m = _model(backbone)
    b = _batch(m)
    m.set_action_stats(b["actions"].reshape(-1, 3).numpy())
    entry = PEFT.get(name)
    strategy = entry.cls(entry.config_cls(**cfg))
    strategy.apply(m, lambda: b)
    return m, b, strategy


def _trainable(m):
    return {n for n, p in m.named_parameters() if p.requires_grad}


@pytest.mark.parametrize("backbone", ["openvla", "pi0", "gr00t"])
def test_trainable_counts_match_each_claim(backbone):
    full, _, _ = _apply("full", backbone)
    assert full.num_trainable() == full.num_parameters()
    probe, _, _ = _apply("linear-probe", backbone)
    action = {id(p) for p in probe.param_groups()["action"]}
    assert probe.num_trainable() == sum(p.numel() for p in probe.parameters() if id(p) in action)
    assert 0 < probe.num_trainable() < full.num_trainable()
    adapter, _, _ = _apply("adapter", backbone, bottleneck=4)
    extra = {n for n in _trainable(adapter) if ".adapter." in n}
    d, layers = adapter.cfg.d_model, len(adapter.trunk.fusion.layers)
    assert sum(dict(adapter.named_parameters())[n].numel() for n in extra) == layers * (2 * d * 4 + 4 + d)
    lora, _, _ = _apply("lora", backbone, rank=2)
    names = _trainable(lora)
    assert any("lora_A" in n for n in names) and not any("base_layer" in n for n in names)
    assert lora.num_trainable() < full.num_trainable()
    qlora, _, _ = _apply("qlora", backbone, rank=2)
    assert qlora.num_trainable() == lora.num_trainable()
    sel, _, strategy = _apply("selective-lora", backbone, rank=2, fraction=0.5)
    lora_layers = {n.split(".lora_A")[0] for n in _trainable(sel) if "lora_A" in n}
    assert lora_layers == set(strategy.selected) and 0 < len(lora_layers) < len(
        {n.split(".lora_A")[0] for n in names if "lora_A" in n}
    )


def test_lora_and_adapter_act_at_evaluation_and_merge_is_exact():
    m, b, _ = _apply("lora", rank=4)
    obs = {k: b[k] for k in ("images", "state", "instruction")}
    m.eval()
    with torch.no_grad():
        before = m.features(obs)["z_o"].clone()
        for n, p in m.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.5)  # zero-initialised B: make the adapter matter
        after = m.features(obs)["z_o"].clone()
    assert not torch.allclose(before, after, atol=1e-4)  # eval really goes through LoRA
    from peft.tuners.lora import LoraLayer

    layers = [mod for mod in m.modules() if isinstance(mod, LoraLayer)]
    with torch.no_grad():
        for mod in layers:
            mod.merge()
        merged = m.features(obs)["z_o"].clone()
        for mod in layers:
            mod.unmerge()
        unmerged = m.features(obs)["z_o"].clone()
    assert torch.allclose(merged, after, atol=1e-4) and torch.allclose(unmerged, after, atol=1e-5)

    a, b2, _ = _apply("adapter", bottleneck=4)
    a.eval()
    obs = {k: b2[k] for k in ("images", "state", "instruction")}
    with torch.no_grad():
        base = a.features(obs)["z_o"].clone()  # zero-initialised up-projection: unchanged
        for n, p in a.named_parameters():
            if ".adapter.up" in n:
                p.normal_(0, 0.5)
        assert not torch.allclose(base, a.features(obs)["z_o"], atol=1e-4)


def test_teacher_copy_of_an_adapted_model_uses_its_own_adapters():
    import copy

    a, b, _ = _apply("adapter", bottleneck=4)
    t = copy.deepcopy(a)
    obs = {k: b[k] for k in ("images", "state", "instruction")}
    with torch.no_grad():
        for n, p in a.named_parameters():
            if ".adapter.up" in n:
                p.normal_(0, 0.5)
        assert not torch.allclose(a.features(obs)["z_o"], t.features(obs)["z_o"], atol=1e-4)


@pytest.mark.parametrize("backbone", ["openvla", "octo"])
def test_qlora_base_is_really_4bit_and_trains_like_lora(backbone):
    import copy

    from adapters.peft_strategies import quantized_modules
    from harness.api.backbone import logical_numel

    wanted = set(_model(backbone).quantizable_linears())
    lora, b, _ = _apply("lora", backbone, rank=2)
    q, _, _ = _apply("qlora", backbone, rank=2)
    quantized = {n.removesuffix(".base_layer") for n in quantized_modules(q)}
    assert quantized == wanted and len(quantized) >= 4
    for name in quantized_modules(q):
        w = q.get_submodule(name).weight
        assert w.dtype == torch.uint8 and not w.requires_grad
        assert w.numel() * 2 == logical_numel(w)  # two 4-bit values per byte
    # Same LoRA factors and head train; the logical model size is the same, its storage smaller.
    assert q.num_trainable() == lora.num_trainable() and q.num_parameters() == lora.num_parameters()
    assert q.model_bytes() < lora.model_bytes()
    obs = {k: b[k] for k in ("images", "state", "instruction")}
    lora.eval(), q.eval()
    with torch.no_grad():
        zl, zq = lora.features(obs)["z_o"], q.features(obs)["z_o"]
    assert not torch.equal(zl, zq) and torch.allclose(zl, zq, atol=0.5)  # NF4 rounding, not a different model
    # Resume: the state dict loads back into a freshly quantised copy; a different base is refused.
    other = copy.deepcopy(q)
    other.load_state_dict(q.state_dict())
    state = q.state_dict()
    key = next(k for k in state if k.endswith("base_layer.weight") and state[k].dtype == torch.uint8)
    state[key] = state[key] ^ 1
    with pytest.raises(ValueError, match="frozen 4-bit base"):
        other.load_state_dict(state)
    q.train()
    opt = torch.optim.Adam([p for p in q.parameters() if p.requires_grad], lr=2e-3)
    torch.manual_seed(1)
    first = q.loss(b).mean()
    for _ in range(30):
        loss = q.loss(b).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss) < float(first)
    assert all(q.get_submodule(n).weight.grad is None for n in quantized_modules(q))


def test_strategies_reach_a_backbone_only_through_its_capabilities():
    """A backbone of its own design (no ``trunk``, other module names) gets LoRA, adapters and
    QLoRA on exactly the layers its capabilities name; the strategies match no module paths."""
    import re

    from harness.api.backbone import Backbone

    class Own(Backbone):
        """A two-block MLP policy with its own names (test)."""

        def __init__(self) -> None:
            torch.nn.Module.__init__(self)
            self.cfg = type("C", (), {"d_model": 8})()
            self.blocks = torch.nn.ModuleList(torch.nn.Linear(8, 8) for _ in range(2))
            self.key, self.out = torch.nn.Linear(8, 8), torch.nn.Linear(8, 2)

        def forward(self, x):
            for blk in self.blocks:
                x = torch.relu(blk(x))
            return self.out(x + self.key(x))

        def adaptable_linears(self):
            return {f"blocks.{i}": m for i, m in enumerate(self.blocks)}

        def fusion_layers(self):
            return list(self.blocks)

        def quantizable_linears(self):
            return {**self.adaptable_linears(), "key": self.key}

        def param_groups(self):
            return {"semantic": [*self.blocks.parameters(), *self.key.parameters()], "action": [*self.out.parameters()]}

        loss = predict = features = image_features = None

    assert set(Own.supported_peft()) == set(PEFT.names())
    for name, cfg in (("lora", {"rank": 2}), ("adapter", {"bottleneck": 2}), ("qlora", {"rank": 2})):
        m = Own()
        entry = PEFT.get(name)
        entry.cls(entry.config_cls(**cfg)).apply(m)
        trained = {n for n, p in m.named_parameters() if p.requires_grad}
        assert {n for n in trained if n.startswith("out.")} == {"out.weight", "out.bias"}
        extra = {re.sub(r"\.(lora_[AB]|adapter)\..*", "", n) for n in trained if not n.startswith("out.")}
        assert extra == {"blocks.0", "blocks.1"}, (name, extra)  # never the key, nor the head
        assert m(torch.zeros(3, 8)).shape == (3, 2)
    from adapters.peft_strategies import quantized_modules

    assert {n.removesuffix(".base_layer") for n in quantized_modules(m)} == {"blocks.0", "blocks.1", "key"}
    import inspect
    import sys

    assert "trunk" not in inspect.getsource(sys.modules[PEFT.get("lora").cls.__module__])  # no path into one design
