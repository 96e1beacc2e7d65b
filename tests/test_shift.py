"""Target shifts (``suite.shift``): cold keeps every key it had, warm changes what its docstring says."""

import numpy as np
import pytest
from conftest import expert_episode

from harness.api.errors import UsageError
from harness.api.registry import SUITES, load_plugins
from harness.config import resolve
from harness.experiments.presets import Options, expand

load_plugins()


def test_cold_is_the_target_before_shifts_existed():
    for name in ("dmc-reacher", "simpler-pick", "libero-spatial"):
        suite = SUITES.get(name).cls()
        assert getattr(suite.cfg, "shift", "cold") == "cold"
        assert "shift" not in suite.config_key(suite.tasks())  # demo and pretraining caches keep their keys
    cfg = resolve(flags={"suite.name": "dmc-reacher"})
    warm = resolve(overrides={"suite.shift": "warm"}, flags={"suite.name": "dmc-reacher"})
    assert cfg.config_hash() != warm.config_hash()
    assert (
        resolve(overrides={"suite.shift": "cold"}, flags={"suite.name": "dmc-reacher"}).config_hash()
        == cfg.config_hash()
    )


def test_dmc_warm_targets_run_on_the_pretraining_robot_from_a_stronger_pretraining():
    entry = SUITES.get("dmc-reacher")
    warm = entry.cls(entry.config_cls(shift="warm"))
    assert warm.action_map(warm.tasks()[0]).is_identity
    assert not entry.cls().action_map(entry.cls().tasks()[0]).is_identity
    cfg = resolve(overrides={"suite.shift": "warm"}, flags={"suite.name": "dmc-reacher"})
    for key, value in entry.cls.shift_defaults["warm"].items():
        section, name = key.split(".")
        assert getattr(getattr(cfg, section), name) == value
        assert cfg.provenance[key] == "suite:dmc-reacher:warm"
    cold = resolve(flags={"suite.name": "dmc-reacher"})
    assert cold.pretrain.demos_per_task != cfg.pretrain.demos_per_task  # another checkpoint


def test_simpler_pick_warm_pretrains_on_its_own_tasks_and_turns_the_target_robot():
    entry = SUITES.get("simpler-pick")
    warm = entry.cls(entry.config_cls(shift="warm", arrangements="fixed", target_turn=45.0))
    targets, sources = warm.tasks(), warm.source_tasks()
    assert not {t.id for t in targets} & {t.id for t in sources}
    assert {t.instruction for t in sources} == {t.instruction for t in targets}  # the same tasks ...
    assert all(s.params["objects"] == targets[0].params["objects"] for s in sources)
    turned, plain = warm.action_map(targets[0]), warm.action_map(sources[0])  # ... on another robot
    assert plain.is_identity and not turned.is_identity
    a = np.array([1.0, 0.0, 0.3, 0.0, 0.0, 0.0, -1.0])
    np.testing.assert_allclose(turned.to_robot(a)[:2], [np.sqrt(0.5), np.sqrt(0.5)])
    np.testing.assert_allclose(turned.to_robot(a)[2:], a[2:])
    assert len(warm.all_instructions()) == len(targets)  # once each
    assert "shift" in warm.config_key(sources)  # its own pretraining
    cfg = resolve(overrides={"suite.shift": "warm"}, flags={"suite.name": "simpler-pick"})
    assert cfg.suite_cfg.target_turn == entry.cls.warm_turn and cfg.data.demos_per_task == 50
    with pytest.raises(UsageError, match="unknown suite.shift 'warm' for suite simpler-move; valid: cold"):
        resolve(overrides={"suite.shift": "warm"}, flags={"suite.name": "simpler-move"})


def test_libero_spatial_warm_pretrains_on_its_own_tasks_and_turns_the_target_robot():
    entry = SUITES.get("libero-spatial")
    warm = entry.cls(entry.config_cls(shift="warm", target_turn=45.0))
    targets, sources = warm.tasks(), warm.source_tasks()
    assert [s.id for s in sources] == [f"source-{t.id}" for t in targets]  # the same tasks ...
    assert [(s.instruction, s.params) for s in sources] == [(t.instruction, t.params) for t in targets]
    turned, plain = warm.action_map(targets[0]), warm.action_map(sources[0])  # ... on another robot
    assert plain.is_identity and not turned.is_identity
    a = np.array([1.0, 0.0, 0.3, 0.0, 0.0, 0.0, -1.0])
    np.testing.assert_allclose(turned.to_robot(a)[:2], [np.sqrt(0.5), np.sqrt(0.5)])
    assert warm.config_key(sources) == entry.cls(entry.config_cls(shift="warm")).config_key(sources)  # any turn
    assert warm.config_key(sources) != entry.cls().config_key(entry.cls().source_tasks())
    cold = entry.cls()
    assert cold.source_tasks()[0].id not in {t.id for t in sources}  # cold pretrains on other tasks
    cfg = resolve(overrides={"suite.shift": "warm"}, flags={"suite.name": "libero-spatial"})
    assert (
        cfg.suite_cfg.target_turn == entry.cls.warm_turn == 4.0
        and cfg.provenance["suite.target_turn"] == "suite:libero-spatial:warm"
    )
    # the warm schedule is its own (chosen on validation states), and the cold one keeps the suite's
    assert (
        cfg.train.steps == entry.cls.warm_steps == 750 and cfg.provenance["train.steps"] == "suite:libero-spatial:warm"
    )
    assert resolve(flags={"suite.name": "libero-spatial"}).train.steps == entry.cls.defaults["train.steps"] == 6000
    assert (
        resolve(
            overrides={"suite.shift": "warm", "train.steps": "100"}, flags={"suite.name": "libero-spatial"}
        ).train.steps
        == 100
    )
    with pytest.raises(UsageError, match="suite.target_turn 200 must be in"):
        resolve(overrides={"suite.target_turn": "200"}, flags={"suite.name": "libero-spatial"})


def test_headroom_preset_has_a_row_set_per_shift():
    cells = expand("headroom", Options(suites=("dmc-reacher", "libero-spatial"), seeds=2))
    shifts = {(c.suite, dict(c.sets).get("suite.shift", "cold")) for c in cells}
    assert shifts == {("dmc-reacher", s) for s in ("cold", "warm")} | {("libero-spatial", s) for s in ("cold", "warm")}
    warm = [c for c in cells if dict(c.sets).get("suite.shift") == "warm"]
    assert {c.column for c in warm} == {"dmc-reacher (warm)", "libero-spatial (warm)"} and len(warm) == 2 * (1 + 2 + 2)
    assert np.unique([c.resolve("default").config_hash() for c in cells]).size == len(cells)


def test_target_gain_scales_the_target_robots_actuators_and_the_expert_hands_back_the_policy_action():
    entry = SUITES.get("dmc-reacher")
    suite = entry.cls(entry.config_cls(shift="warm", target_gain=1.5))
    amap = suite.action_map(suite.tasks()[0])
    a = np.array([0.2, -0.4])
    np.testing.assert_allclose(amap.to_robot(a), 1.5 * a)
    np.testing.assert_allclose(amap.to_policy(amap.to_robot(a)), a)
    assert suite.action_map(suite.source_tasks()[0]).is_identity  # the pretraining robot is unchanged
    cold = entry.cls(entry.config_cls(target_gain=2.0))
    np.testing.assert_allclose(cold.action_map(cold.tasks()[0]).to_robot(a), 2.0 * suite.rewiring.to_robot(a))
    with pytest.raises(UsageError, match="suite.target_gain 0 must be in"):
        resolve(overrides={"suite.target_gain": "0"}, flags={"suite.name": "dmc-reacher"})


def test_a_turn_of_90_degrees_is_the_rewiring_and_a_smaller_one_mixes_the_actuators():
    entry = SUITES.get("dmc-reacher")
    a = np.array([0.3, -0.7])
    full = entry.cls(entry.config_cls(shift="warm", target_turn=90.0))
    t = full.tasks()[0]
    np.testing.assert_allclose(full.action_map(t).to_robot(a), entry.cls().rewiring.to_robot(a), atol=1e-12)
    mild = entry.cls(entry.config_cls(shift="warm", target_turn=30.0)).action_map(t)
    np.testing.assert_allclose(np.linalg.norm(mild.to_robot(a)), np.linalg.norm(a))
    np.testing.assert_allclose(mild.to_policy(mild.to_robot(a)), a, atol=1e-12)
    assert not mild.is_identity


def test_the_libero_expert_hands_a_turned_robot_the_policy_action_that_moves_it():
    """At 90 degrees a command read unturned drives x into y: only the expert's ``to_policy`` lets it succeed."""
    entry = SUITES.get("libero-spatial")
    suite = entry.cls(entry.config_cls(shift="warm", target_turn=90.0, pictures=False, expert="funnel"))
    ok = []
    for task in suite.tasks()[:2]:
        env = suite.make_env(task, 32)
        ok.append(expert_episode(suite, env, task, 0)["is_success"])
        env.close()
    assert all(ok), ok
