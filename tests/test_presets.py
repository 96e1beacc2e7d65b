"""Presets: one per table of the paper; every cell resolves; keys are distinct and stable."""

import pytest

from harness.api.errors import UsageError
from harness.api.registry import load_plugins
from harness.experiments.presets import PRESETS, Options, expand

load_plugins()

TABLES = {
    "headroom",
    "main",
    "cross-benchmark",
    "many-model",
    "label-ratio",
    "few-shot",
    "efficiency",
    "ablation-components",
    "ablation-reliability",
    "ablation-teacher",
    "robustness",
}


def test_every_table_has_a_preset_whose_cells_resolve_to_distinct_keys():
    assert set(PRESETS) == TABLES
    for name in PRESETS:
        cells = expand(name, Options(seeds=2))
        keys = [c.resolve("default").config_hash() for c in cells]
        assert len(set(keys)) == len(keys), name  # no cell twice
        assert {c.group for c in cells} <= {"zero-shot", "supervised", "semi-supervised"}
        assert all(c.row and c.column for c in cells)
        zero = [c for c in cells if c.method == "zero-shot"]
        assert all(c.seed == 0 for c in zero)  # nothing trains: one seed is the whole cell


def test_preset_shapes_follow_the_paper():
    main = expand("main", Options())
    assert {c.suite for c in main} == {"libero-spatial", "libero-object", "libero-goal", "libero-long"}
    assert {(c.method, c.peft) for c in main if c.method == "semivla"} == {
        ("semivla", p) for p in ("adapter", "lora", "qlora", "selective-lora", "full")
    }
    ratios = {c.label_ratio for c in expand("label-ratio", Options())}
    assert ratios == {0.01, 0.05, 0.1, 0.2, 1.0}
    shots = expand("few-shot", Options())
    assert {c.shots for c in shots if c.method != "zero-shot"} == {1, 5, 10, 20}
    assert all(dict(c.sets)["data.demos_per_task"] == "40" for c in shots)
    rel = {dict(c.sets)["method.reliability"] for c in expand("ablation-reliability", Options())}
    assert rel == {"confidence", "vl", "act", "temp", "vl,act", "vl,act,temp"}
    teacher = {dict(c.sets)["method.teacher_update"] for c in expand("ablation-teacher", Options())}
    assert teacher == {"frozen", "ema", "reliability-ema", "bpa"}
    assert {c.variant for c in expand("robustness", Options())} == {"unseen-task", "lighting", "object", "distractor"}
    many = expand("many-model", Options(suites=("dmc-reacher",), methods=("semivla",)))
    assert {c.backbone for c in many} == {"octo", "openvla", "openvla-oft", "pi0-fast", "pi0", "gr00t"}


def test_selection_narrows_and_bad_names_are_one_line_errors():
    cells = expand("main", Options(suites=("dmc-reacher",), methods=("supervised",), seeds=3))
    assert {c.method for c in cells} == {"supervised"} and {c.seed for c in cells} == {0, 1, 2}
    with pytest.raises(UsageError, match="unknown preset 'mian'; valid presets: main"):
        expand("mian", Options())
    with pytest.raises(UsageError, match="unknown suite 'libero'; valid: "):
        expand("main", Options(suites=("libero",)))
    # an evaluation-only backbone cannot train: the error names what the selection leaves
    with pytest.raises(UsageError, match="preset main has no row for method 'supervised'.*its methods: zero-shot"):
        expand("main", Options(backbones=("remote",), methods=("supervised",)))
    # a registered method a preset without SemiVLA rows cannot place is named, with the methods it has
    with pytest.raises(
        UsageError,
        match="preset headroom has no row for method 'semivla' and no SemiVLA row it could join as; "
        "its methods: supervised, zero",
    ):
        expand("headroom", Options(suites=("dmc-reacher",), methods=("supervised", "semivla")))


def test_a_method_a_preset_lacks_joins_it_as_semivla_does():
    opts = Options(suites=("dmc-reacher",), methods=("supervised", "fixmatch"))
    cells = expand("main", opts)
    semivla = expand("main", Options(suites=("dmc-reacher",), methods=("semivla",)))
    joined = [c for c in cells if c.method == "fixmatch"]
    assert [(c.peft, c.row) for c in joined] == [(c.peft, c.row.replace("SemiVLA", "FixMatch-VLA")) for c in semivla]
    assert {c.group for c in joined} == {c.group for c in semivla}
    assert {c.method for c in cells} == {"supervised", "fixmatch"}


def test_a_backbone_a_preset_lacks_joins_it_as_openvla_does():
    from harness.api.registry import BACKBONES

    base = expand("main", Options(suites=("dmc-reacher",)))
    cells = expand("main", Options(suites=("dmc-reacher",), backbones=("openvla", "octo")))
    octo = [c for c in cells if c.backbone == "octo"]
    assert [(c.method, c.peft) for c in octo] == [(c.method, c.peft) for c in base]
    assert len({c.row for c in cells}) == len({(c.row, c.backbone) for c in cells})  # no row holds two backbones
    # an evaluation-only backbone joins the zero-shot rows only
    remote = [c for c in expand("main", Options(suites=("dmc-reacher",), backbones=("remote",)))]
    assert {c.method for c in remote} == {"zero-shot"} and BACKBONES.get("remote").cls.evaluation_only


def test_cli_arguments_reproduce_the_cell():
    from harness.cli import build_parser, cmd_run  # noqa: F401 - the parser is the one `harness run` uses
    from harness.config import parse_set, resolve

    for cell in expand("ablation-components", Options(suites=("dmc-reacher",), seeds=2)):
        args = build_parser().parse_args(cell.cli_args("smoke"))
        flags = {
            "method.name": args.method,
            "backbone.name": args.backbone,
            "suite.name": args.suite,
            "peft.name": args.peft,
            "data.label_ratio": args.label_ratio,
            "data.shots": args.shots,
            "seed": args.seed,
            "eval.variant": args.variant,
        }
        cfg = resolve(profile=args.profile, overrides=parse_set(args.set), flags=flags)
        assert cfg.config_hash() == cell.resolve("smoke").config_hash()


def test_a_plugin_preset_registered_through_the_api_expands_like_a_built_in_one():
    from harness.api import PRESETS, Preset, PresetRow
    from harness.experiments.presets import get_preset, preset_names

    @PRESETS.register("test-table")
    class Table(Preset):
        """A plug-in's table (test)."""

        caption = "Test table"
        default_suites = ("dmc-reacher", "dmc-point-mass")

        def rows(self):
            return [PresetRow("supervised"), PresetRow("semivla", sets=(("method.tau_r", "0.1"),), label="SemiVLA tau")]

    try:
        assert "test-table" in preset_names() and get_preset("test-table").caption == "Test table"
        cells = expand("test-table", Options(seeds=2))
        assert {(c.method, c.suite, c.seed) for c in cells} == {
            (m, s, seed)
            for m in ("supervised", "semivla")
            for s in ("dmc-reacher", "dmc-point-mass")
            for seed in (0, 1)
        }
        assert {c.row for c in cells} == {"openvla", "SemiVLA tau"}  # a supervised row is named after its backbone
        assert all(dict(c.sets) == {"method.tau_r": "0.1"} for c in cells if c.method == "semivla")
        # the selection flags narrow it, and a method it lacks joins as a copy of its SemiVLA rows
        assert {c.suite for c in expand("test-table", Options(suites=("dmc-reacher",)))} == {"dmc-reacher"}
        joined = expand("test-table", Options(methods=("fixmatch",)))
        assert {c.row for c in joined} == {"FixMatch-VLA tau"}
    finally:
        PRESETS._entries.pop("test-table")
    with pytest.raises(UsageError, match="unknown preset 'test-table'; valid presets: main"):
        get_preset("test-table")
