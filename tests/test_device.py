"""Device-agnostic tensors: no method or backbone creates a tensor on torch's default device.

There is no GPU here, so the check runs on the CPU with the *default* device set to ``meta``: any
tensor made without ``device=`` (or a random draw whose device follows the default) lands on meta
and the next operation with the model's CPU tensors fails. On a GPU the same code would otherwise
mix CPU and CUDA tensors.
"""

import pytest
import torch
from test_heads import HEADS, _method, _model

from harness.api.method import OptimConfig
from harness.api.registry import METHODS, load_plugins

load_plugins()


@pytest.mark.parametrize("backbone", HEADS)
def test_every_method_step_pseudo_labels_and_prediction_follow_the_model_device(backbone):
    for method in [e.name for e in METHODS if e.cls.trains]:
        model, m, b, unl = _method(backbone, method, lambda f: 0.0, 4)  # the last stage: every part runs
        m.train_step(b, unl if m.uses_unlabeled else None, 0)  # teachers and optimiser exist
        with torch.device("meta"):
            m.train_step(b, unl if m.uses_unlabeled else None, 1)
            m.pseudo_actions(unl)
            model.eval()
            model.predict({k: b[k] for k in ("images", "state", "instruction")}, with_features=True)


def test_device_names_resolve_and_a_missing_gpu_is_one_line():
    from harness.api.errors import UsageError
    from harness.config import parse_set, resolve
    from harness.device import resolve_device, resolve_precision

    assert resolve_device("cpu").type == "cpu" and resolve_precision("auto", resolve_device("cpu")) == "fp32"
    with pytest.raises(UsageError, match=r"unknown train.device 'gpu'; valid: auto, cpu, cuda, cuda:N"):
        resolve(overrides=parse_set(["train.device=gpu"]))
    with pytest.raises(UsageError, match=r"unknown train.precision 'fp16'; valid: auto, fp32, bf16"):
        resolve(overrides=parse_set(["train.precision=fp16"]))
    if not torch.cuda.is_available():
        with pytest.raises(UsageError, match=r"^train.device cuda: torch .* sees no CUDA device; use --device cpu"):
            resolve(flags={"train.device": "cuda"})
        assert resolve().config_hash() == resolve(flags={"train.device": "cpu"}).config_hash()  # auto is the CPU here
    # the CPU in fp32 leaves a cell's key as it was before devices existed; bf16 is another cell
    assert resolve(overrides=parse_set(["train.precision=bf16"])).config_hash() != resolve().config_hash()


def test_a_method_moves_its_own_modules_and_index_tensors():
    model = _model("openvla")
    entry = METHODS.get("semivla")
    m = entry.cls(model, entry.config_cls(), OptimConfig(total_steps=4))
    m.to(torch.device("meta"))  # stands for the GPU: every tensor the method holds must follow
    assert m.instruction_ids.device.type == "meta" and next(m.predictor.parameters()).device.type == "meta"
    assert next(m.vl_proj.parameters()).device.type == "meta" and next(model.parameters()).device.type == "meta"
