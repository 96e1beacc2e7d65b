"""An out-of-tree plug-in, installed as a (fake) distribution with a `harness.plugins` entry point."""

import textwrap

import pytest
from conftest import harness_subprocess, tracker

PLUGIN = '''
"""A plug-in method living outside the harness tree."""
from dataclasses import dataclass

from harness.api.registry import METHODS
from methods.supervised import Supervised


@dataclass
class HalfLRConfig:
    """Scales the supervised loss."""

    scale: float = 0.5


@METHODS.register("halfscale")
class HalfScale(Supervised):
    """HalfScale: supervised with a scaled loss (plug-in test)."""

    Config = HalfLRConfig

    def train_step(self, labeled, unlabeled, step):
        self.student.train()
        loss = self.cfg.scale * self.student.loss(labeled).mean()
        return {"loss": float(loss.detach()), "grad_norm": self.optimize(loss)}
'''


def _install_fake_distribution(root, source=PLUGIN):
    (root / "harness_plugin_demo").mkdir(parents=True)
    (root / "harness_plugin_demo" / "__init__.py").write_text(textwrap.dedent(source))
    dist = root / "harness_plugin_demo-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: harness-plugin-demo\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[harness.plugins]\ndemo = harness_plugin_demo\n")


@pytest.mark.slow
def test_plugin_appears_in_list_and_runs(tmp_path, home):
    site = tmp_path / "site"
    _install_fake_distribution(site)
    env = {"PYTHONPATH": str(site)}
    listed = harness_subprocess("list", "methods", env_extra=env)
    assert listed.returncode == 0, listed.stderr
    assert "halfscale" in listed.stdout and "plug-in test" in listed.stdout

    ran = harness_subprocess(
        "run",
        "--profile",
        "smoke",
        "--method",
        "halfscale",
        "--set",
        "method.scale=0.25",
        "--set",
        "train.steps=6",
        "--set",
        "eval.episodes_per_task=1",
        env_extra=env,
    )
    assert ran.returncode == 0, ran.stderr[-2000:]
    runs = tracker().finished_runs()
    assert [r.data.tags["method"] for r in runs] == ["halfscale"]
    assert runs[0].data.params["method.scale"] == "0.25"

    without = harness_subprocess("list", "methods")
    assert "halfscale" not in without.stdout


BROKEN = '''
"""Two broken plug-in methods that `harness check-plugin` must catch."""
import random

import h5py
import numpy as np

from harness.api import METHODS, data_dir
from methods.supervised import Supervised


@METHODS.register("unseeded")
class Unseeded(Supervised):
    """Unseeded: supervised with loss noise from the OS, not from its seeded generator (plug-in test)."""

    def train_step(self, labeled, unlabeled, step):
        self.student.train()
        loss = (1 + 0.1 * random.SystemRandom().random()) * self.student.loss(labeled).mean()
        return {"loss": float(loss.detach()), "grad_norm": self.optimize(loss)}


@METHODS.register("leaky")
class Leaky(Supervised):
    """Leaky: scales its loss by the recorded actions in the demonstration cache (plug-in test)."""

    uses_unlabeled = True

    def train_step(self, labeled, unlabeled, step):
        if not hasattr(self, "leak"):  # every recorded action, the unlabelled trajectories' included
            total = 0.0
            for path in sorted((data_dir() / "demos").rglob("*.hdf5")):
                with h5py.File(path, "r") as f:
                    total += sum(float(np.abs(f["data"][k]["actions"][()]).sum()) for k in f["data"])
            self.leak = total
        self.student.train()
        loss = (1 + 1e-3 * self.leak) * self.student.loss(labeled).mean()
        return {"loss": float(loss.detach()), "grad_norm": self.optimize(loss)}
'''


@pytest.mark.slow
@pytest.mark.parametrize(
    "name,check,caught",
    [("unseeded", "same-seed", "same seed, same result"), ("leaky", "hidden-actions", "hidden actions")],
)
def test_check_plugin_catches_a_broken_method(tmp_path, home, name, check, caught):
    site = tmp_path / "site"
    _install_fake_distribution(site, BROKEN)
    ran = harness_subprocess(
        "check-plugin", name, "--checks", check, "--home", str(home), env_extra={"PYTHONPATH": str(site)}
    )
    assert ran.returncode == 1, ran.stdout[-3000:] + ran.stderr[-2000:]
    assert "PASS  smoke cell:" in ran.stdout and f"FAIL  {caught}:" in ran.stdout, ran.stdout
