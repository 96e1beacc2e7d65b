"""An out-of-tree plug-in, installed as a (fake) distribution with a `harness.plugins` entry point."""

import textwrap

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


def _install_fake_distribution(root):
    (root / "harness_plugin_demo").mkdir(parents=True)
    (root / "harness_plugin_demo" / "__init__.py").write_text(textwrap.dedent(PLUGIN))
    dist = root / "harness_plugin_demo-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: harness-plugin-demo\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[harness.plugins]\ndemo = harness_plugin_demo\n")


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
