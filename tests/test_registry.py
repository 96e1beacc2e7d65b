import subprocess
import sys

import pytest
from conftest import REPO, harness_subprocess, run_cli

from harness.api.errors import HarnessError, UsageError
from harness.api.registry import METHODS, Registry, load_plugins

load_plugins()


def test_unknown_name_is_one_line_with_valid_names_and_closest_match():
    with pytest.raises(UsageError) as exc:
        METHODS.get("pseudo-action")
    msg = str(exc.value)
    assert "\n" not in msg
    assert "'pseudo-action'" in msg and "supervised" in msg and "did you mean 'pseudoaction'" in msg


def test_unknown_name_exits_2(capsys, empty_home):
    assert run_cli("run", "--backbone", "openvlaa") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "openvlaa" in err[0] and "did you mean 'openvla'" in err[0]


def test_duplicate_registration_refused():
    reg = Registry("thing")

    @reg.register("a")
    class A:
        """An A."""

    with pytest.raises(HarnessError):

        @reg.register("a")
        class B:
            """Another."""

    assert reg.get("a").description == "An A."


def test_list_shows_builtins_without_importing_simulators():
    code = (
        "import sys; from harness.cli import main; main(['list']);"
        "bad=[m for m in ('mujoco','dm_control','robosuite','mani_skill','sapien') if m in sys.modules];"
        "print('IMPORTED', bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True).stdout
    for name in ("openvla", "supervised", "pseudoaction", "dmc-reacher", "dmc-point-mass"):
        assert name in out
    assert "IMPORTED []" in out


def test_list_one_kind():
    r = harness_subprocess("list", "suites")
    assert r.returncode == 0
    assert "dmc-reacher" in r.stdout and "supervised" not in r.stdout


@pytest.mark.slow  # needs the smoke demo cache (about 35 s to build when no other test has)
def test_list_suites_details_reads_the_expert_from_cached_demos(home):
    r = harness_subprocess("list", "suites", "--details")
    assert r.returncode == 0, r.stderr
    block = r.stdout.split("dmc-reacher ")[1].split("dmc-reacher-hard")[0]
    assert "target robot: rewired" in block and "expert reacher-minjerk" in block
    # the smoke demos of the test session's cache: measured, not declared
    assert "expert on 8 target tasks (32 demos): success 100%, mean |a_t - a_t-1| 0.0" in block
    assert "no demonstrations cached" in r.stdout.split("dmc-point-mass")[1].split("dmc-reacher")[0]


def test_builtins_register_through_entry_points_and_their_absence_is_one_clear_error(monkeypatch):
    import harness.api.registry as registry

    names = {ep.name for ep in registry.entry_points(group=registry.PLUGIN_GROUP)}
    assert set(registry.BUILTIN) <= names  # declared in pyproject.toml, as a plug-in package declares its own
    monkeypatch.setattr(registry, "_loaded", False)
    monkeypatch.setattr(registry, "entry_points", lambda group: [])
    with pytest.raises(HarnessError, match=r"adapters, methods, suites\) are not registered: install the harness"):
        load_plugins()
