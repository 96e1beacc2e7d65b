from types import SimpleNamespace

import pytest

from harness.api.errors import UsageError
from harness.api.registry import load_plugins
from harness.config import TrainConfig, parse_set, resolve

load_plugins()


def test_resolution_order_default_profile_set_flag():
    cfg = resolve(profile="smoke", overrides=parse_set(["train.steps=7", "seed=3"]), flags={"seed": 5})
    assert cfg.train.steps == 7 and cfg.provenance["train.steps"] == "--set"
    assert cfg.data.image_size == 32 and cfg.provenance["data.image_size"] == "profile:smoke"
    assert cfg.train.lr == 5e-4 and cfg.provenance["train.lr"] == "default"
    assert cfg.seed == 5 and cfg.provenance["seed"] == "flag"
    assert cfg.backbone_cfg.d_model == 32  # the backbone's own smoke profile


def test_flag_beats_set_for_plugin_names_and_values():
    cfg = resolve(
        overrides=parse_set(["method.name=supervised", "data.label_ratio=0.3"]),
        flags={"method.name": "pseudoaction", "data.label_ratio": 0.1},
    )
    assert cfg.method == "pseudoaction" and cfg.data.label_ratio == 0.1


def test_plugin_config_values_are_typed():
    cfg = resolve(flags={"method.name": "pseudoaction"}, overrides=parse_set(["method.warmup_fraction=0.25"]))
    assert cfg.method_cfg.warmup_fraction == 0.25
    cfg = resolve(overrides=parse_set(["backbone.vision_channels=8,8,16"]))
    assert cfg.backbone_cfg.vision_channels == (8, 8, 16)


def test_shots_replace_ratio_and_regime_label():
    cfg = resolve(flags={"data.shots": 3})
    assert cfg.data.label_ratio is None and cfg.label_regime == "shots=3"
    assert resolve(flags={"data.label_ratio": 0.1}).label_regime == "ratio=0.1"


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"flags": {"data.label_ratio": 0.0}}, "label ratio 0 is outside (0, 1]"),
        ({"flags": {"data.label_ratio": 1.2}}, "label ratio 1.2"),
        ({"flags": {"data.shots": 0}}, "shots 0 must be >= 1"),
        ({"flags": {"data.shots": 100000}}, "--shots 100000 exceeds data.demos_per_task 20"),
        ({"overrides": {"train.steps": "0"}}, "train.steps 0"),
        ({"overrides": {"eval.episodes_per_task": "-1"}}, "eval.episodes_per_task -1"),
        ({"overrides": {"train.steps": "ten"}}, "train.steps='ten'"),
        ({"overrides": {"train.stepz": "3"}}, "did you mean 'train.steps'"),
        ({"profile": "fast"}, "unknown profile 'fast'"),
        ({"flags": {"suite.name": "libero"}}, "unknown suite 'libero'"),
    ],
)
def test_bad_values_one_clear_line(kw, needle):
    with pytest.raises(UsageError) as exc:
        resolve(**kw)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("item", ["train.steps", "=3", "steps=3"])
def test_malformed_set(item):
    with pytest.raises(UsageError, match="malformed --set"):
        parse_set([item])


def test_config_hash_ignores_presentation_only():
    a = resolve(profile="smoke")
    b = resolve(profile="smoke", overrides={"eval.videos_per_task": "0", "train.log_every": "5"})
    c = resolve(profile="smoke", overrides={"train.steps": "41"})
    assert a.config_hash() == b.config_hash() != c.config_hash()
    assert resolve(flags={"seed": 1}).config_hash() != resolve(flags={"seed": 2}).config_hash()


def test_a_setting_added_later_keeps_the_keys_of_cells_logged_before_it():
    # The carried headroom store (docs/runs) holds this cell under this key, logged before the
    # LIBERO-style suites had suite.visual_max_faces and suite.antialias.
    flags = {"method.name": "supervised", "suite.name": "libero-spatial", "data.label_ratio": 1.0, "seed": 0}
    cell = resolve(profile="default", flags=flags)
    assert cell.config_hash() == "a02b2d1dde45151c"
    coarse = resolve(profile="default", flags=flags, overrides={"suite.visual_max_faces": "1000"})
    assert coarse.config_hash() != cell.config_hash()


def test_suite_defaults_sit_between_the_dataclass_and_the_profile():
    from harness.api.registry import SUITES

    suite_defaults = SUITES.get("dmc-reacher").cls.defaults
    assert suite_defaults["train.steps"] != TrainConfig().steps
    cfg = resolve(flags={"suite.name": "dmc-reacher"})
    assert cfg.train.steps == suite_defaults["train.steps"] and cfg.provenance["train.steps"] == "suite:dmc-reacher"
    smoke = resolve(profile="smoke", flags={"suite.name": "dmc-reacher"})
    assert smoke.train.steps == 40 and smoke.provenance["train.steps"] == "profile:smoke"
    chosen = resolve(overrides={"train.steps": "123"}, flags={"suite.name": "dmc-reacher"})
    assert chosen.train.steps == 123 and chosen.provenance["train.steps"] == "--set"


def test_a_suite_without_source_tasks_is_refused_before_any_demo_unless_pretraining_is_off():
    from harness.api.registry import SUITES
    from suites.dmc import ReacherSuite

    @SUITES.register("test-no-sources")
    class NoSources(ReacherSuite):
        """A reacher whose author wrote no source tasks (test)."""

        def source_tasks(self):
            return []

    try:
        with pytest.raises(
            UsageError, match="suite test-no-sources defines no source tasks to pretrain on; set pretrain.use=false"
        ):
            resolve(flags={"suite.name": "test-no-sources"})
        cfg = resolve(flags={"suite.name": "test-no-sources"}, overrides=parse_set(["pretrain.use=false"]))
        assert cfg.suite == "test-no-sources" and not cfg.pretrain.use
    finally:
        SUITES._entries.pop("test-no-sources")  # later tests list every registered suite
    assert NoSources().variants() == ReacherSuite().variants()
    from harness.api.suite import Suite

    # the base claims only what needs no env; a suite adds the perturbations its envs implement
    assert Suite.perturbations == () and Suite.variants(SimpleNamespace(perturbations=())) == ("unseen-task",)
    assert NoSources().variants() == ("unseen-task", *ReacherSuite.perturbations)


def test_a_backbone_without_peft_capabilities_refuses_the_strategies_that_need_them_in_one_line():
    from harness.api.backbone import Backbone
    from harness.api.registry import BACKBONES, PEFT

    @BACKBONES.register("test-no-trunk")
    class NoTrunk(Backbone):
        """A backbone of its own design (test)."""

    try:
        assert NoTrunk.supported_peft() == ("full", "linear-probe")
        assert set(BACKBONES.get("openvla").cls.supported_peft()) == set(PEFT.names())
        with pytest.raises(
            UsageError,
            match="peft lora needs the backbone capabilities adaptable_linears; backbone "
            "test-no-trunk supports: full, linear-probe",
        ):
            resolve(flags={"backbone.name": "test-no-trunk", "peft.name": "lora"})
        assert resolve(flags={"backbone.name": "test-no-trunk", "peft.name": "linear-probe"}).peft == "linear-probe"
    finally:
        BACKBONES._entries.pop("test-no-trunk")


def test_the_profile_is_credited_to_the_flag_that_chose_it():
    assert resolve(profile="smoke").provenance["profile"] == "flag"
    assert resolve().provenance["profile"] == "default"


def test_too_many_shots_are_refused_before_any_demonstration_is_rolled(empty_home, capsys):
    from conftest import run_cli

    assert run_cli("run", "--method", "supervised", "--suite", "dmc-reacher", "--shots", "100000") == 2
    assert "--shots 100000 exceeds data.demos_per_task 20" in capsys.readouterr().err
    assert not (empty_home / "demos").exists()


def test_a_fresh_store_prints_no_migration_chatter(tmp_path, monkeypatch, capfd):
    from conftest import run_cli

    monkeypatch.setenv("HARNESS_HOME", str(tmp_path / "fresh"))
    monkeypatch.delenv("MLFLOW_LOGGING_LEVEL", raising=False)
    assert run_cli("sweep", "--preset", "headroom", "--suites", "dmc-reacher", "--profile", "smoke", "--dry-run") == 0
    out = capfd.readouterr()
    assert "Creating initial MLflow database tables" not in out.out + out.err
    assert "INFO" not in out.err
