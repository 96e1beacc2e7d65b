"""The speed levers of issue 37: the ones on by default change no number, the others are switches in
the cell's key."""

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


def _train(method_name: str, impl: str, steps: int = 4) -> dict[str, torch.Tensor]:
    import bench_methods

    from harness.api.method import OptimConfig
    from harness.api.registry import METHODS

    bench_methods.DEVICE = torch.device("cpu")
    torch.manual_seed(0)
    model = bench_methods.make("supervised", "openvla", steps, 32, last_stage=True).student
    entry = METHODS.get(method_name)
    cfg = entry.config_cls()
    for field in ("warmup_fraction", "bpa_start_fraction"):
        if hasattr(cfg, field):
            setattr(cfg, field, 0.0)
    method = entry.cls(model, cfg, OptimConfig(total_steps=steps, impl=impl))
    g = torch.Generator().manual_seed(1)
    for s in range(steps):
        method.train_step(bench_methods.batch(8, 32, g, True), bench_methods.batch(8, 32, g, False), s)
    return {k: v.detach().clone() for k, v in method.student.state_dict().items()}


@pytest.mark.parametrize("method_name", ["supervised", "semivla", "lam-pseudo"])
def test_the_default_optimizer_gives_the_per_tensor_loops_numbers_bit_for_bit(method_name):
    from harness.api.registry import load_plugins

    load_plugins()
    auto, loop = _train(method_name, "auto"), _train(method_name, "loop")
    assert all(torch.equal(auto[k], loop[k]) for k in loop)
    fused = _train(method_name, "fused")  # a different rounding: the reason it is a switch in the key
    assert any(not torch.equal(fused[k], loop[k]) for k in loop if loop[k].is_floating_point())


def test_a_fused_optimizer_is_in_the_cell_key_and_the_default_is_not():
    from harness.api.errors import UsageError
    from harness.config import parse_set, resolve

    default = resolve(profile="smoke")
    assert "train.optimizer_impl" not in default._result_flat()  # the key of every cell logged before
    assert resolve(profile="smoke", overrides=parse_set(["train.optimizer_impl=auto"])).config_hash() == (
        default.config_hash()
    )
    fused = resolve(profile="smoke", overrides=parse_set(["train.optimizer_impl=fused"]))
    assert fused.config_hash() != default.config_hash()
    with pytest.raises(UsageError, match="unknown train.optimizer_impl 'adam'; valid: auto, loop, foreach, fused"):
        resolve(profile="smoke", overrides=parse_set(["train.optimizer_impl=adam"]))
