"""SIMPLER-style suites on ManiSkill 3 / SAPIEN: pick, move-near and drawer tasks.

SIMPLER-Env evaluates real-robot policies in simulated copies of the Bridge and Google-robot
scenes; those scenes need a download, so these suites keep SIMPLER's three task families on a
primitive-built tabletop: **pick** (grasp the named object and lift it), **move** ("move the red
cube near the blue cube"), **drawer** (open or close the left or right drawer of a cabinet built
from boxes). Instructions come from the task parameters. SIMPLER's visual-matching idea becomes
the suites' robustness variants. Places are named as the camera sees the table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from harness.api.registry import SUITES
from harness.api.specs import Task
from suites.tabletop import TabletopConfig, TabletopSuite


@dataclass
class SimplerConfig(TabletopConfig):
    """Settings of the SIMPLER-style suites (one static camera, as SIMPLER's policies see)."""

    # Layouts of the shuffled scenes (pick, move): "all" permutations of the objects over their
    # slots, "cyclic": the n rotations only, a fixed set of configurations as SIMPLER's scenes have,
    # or "fixed": one layout (every object in its own slot, jitter only).
    arrangements: str = "all"
    object_yaw: float = 0.3

    def validate(self) -> None:
        from harness.api.errors import UsageError
        from suites.layout import ARRANGEMENTS

        super().validate()
        if self.arrangements not in ARRANGEMENTS:
            raise UsageError(f"unknown suite.arrangements {self.arrangements!r}; valid: {', '.join(ARRANGEMENTS)}")


def _obj(name: str, kind: str, colour: str, xy: tuple[float, float]) -> dict[str, Any]:
    return {"name": name, "kind": kind, "colour": colour, "xy": xy}


class _SimplerSuite(TabletopSuite):
    Config = SimplerConfig
    # ManiSkill's pd_ee_delta_pose at its default 20 Hz: position (1 = 10 cm), rotation (1 = 0.1 rad),
    # gripper (1 open, -1 closed)
    default_max_steps = 80  # about 1.5x its expert's longest demonstration
    default_cameras = ("base_camera",)
    expert_version = "simpler-ee-delta-3"  # 2: arm commands rate-limited; 3: phases end on observed state
    target_only_fields = ("arrangements", *TabletopSuite.target_only_fields)  # source scenes are not shuffled either

    scene_key = "objects"

    def make_env(self, task: Task, image_size: int, variant: str | None = None) -> gym.Env:
        from suites.maniskill_sim import ManiSkillTaskEnv

        return ManiSkillTaskEnv(self, task, image_size, variant=variant)

    def expert(self, task: Task):
        from suites.maniskill_sim import SimplerExpert

        return SimplerExpert()

    def source_tasks(self) -> list[Task]:
        # Shared by the three suites: the same skills on colours no target task uses.
        objs = [
            _obj("orange_cube", "cube", "orange", (-0.05, -0.12)),
            _obj("purple_cube", "cube", "purple", (-0.05, 0.12)),
            _obj("orange_cylinder", "cylinder", "orange", (0.08, 0.0)),
        ]
        return [
            self._task("source-pick-orange-cube", "pick up the orange cube", objs, [("lift", "orange_cube")]),
            self._task("source-pick-purple-cube", "pick up the purple cube", objs, [("lift", "purple_cube")]),
            self._task(
                "source-pick-orange-cylinder", "pick up the orange cylinder", objs, [("lift", "orange_cylinder")]
            ),
            self._task(
                "source-move-orange-purple",
                "move the orange cube near the purple cube",
                objs,
                [("near", "orange_cube", "purple_cube")],
            ),
        ]


_PICK_OBJECTS = [
    _obj("red_cube", "cube", "red", (-0.06, -0.14)),
    _obj("blue_cube", "cube", "blue", (-0.06, 0.0)),
    _obj("green_cylinder", "cylinder", "green", (-0.06, 0.14)),
    _obj("yellow_cube", "cube", "yellow", (0.08, -0.07)),
    _obj("red_cylinder", "cylinder", "red", (0.08, 0.07)),
]


@SUITES.register("simpler-pick")
class SimplerPick(_SimplerSuite):
    """SIMPLER-style pick: grasp and lift the object named by colour and shape (ManiSkill Panda).

    Its defaults (measured with ``supervised`` on the validation states, seed 0, 3000 cosine steps,
    20 demos per task): the wrist camera beside the base camera, objects in their own slots
    (``arrangements=fixed``) and not turned (``object_yaw=0``). With the five objects shuffled over
    their slots the policy mostly grasped the wrong object (26-38% at 100% labels); fixed, 76%.
    """

    default_max_steps = 70
    shifts = ("cold", "warm")
    # Warm: pretrained on the target's own five pick tasks (20 demonstrations each, 3000 steps) on the
    # pretraining robot; the target robot's x/y translation is turned (``suite.target_turn``). A first
    # warm (pretrained on the five objects rotated to each other's slots, 4 layouts) scored 0.0%
    # zero-shot on validation states: that policy never found an object in a new place. Zero-shot of
    # this warm pretraining on validation states, by turn: 0 deg (its own robot) 48%, 15 deg 34%,
    # 25 deg 8%, 45 deg 0% (50 episodes each; 20 demos per task, 3000 steps). 15 deg is the turn
    # that keeps most of what the pretrained policy knows.
    warm_turn = 15.0
    shift_defaults = {
        "warm": {
            "suite.target_turn": warm_turn,
            "pretrain.demos_per_task": 20,
            "pretrain.steps": 3000,
            "data.demos_per_task": 50,
        }
    }
    defaults = {
        "train.steps": 3000,
        "train.schedule": "cosine",
        "data.demos_per_task": 20,
        "suite.cameras": ("base_camera", "hand_camera"),
        "suite.arrangements": "fixed",
        "suite.object_yaw": 0.0,
    }

    def source_tasks(self) -> list[Task]:
        if self.cfg.shift != "warm":
            return super().source_tasks()
        return [  # the target tasks themselves, in their own layout, on the pretraining robot
            self._task(
                f"source-pick-{o['name'].replace('_', '-')}",
                f"pick up the {o['colour']} {o['kind']}",
                _PICK_OBJECTS,
                [("lift", o["name"])],
            )
            for o in _PICK_OBJECTS
        ]

    def tasks(self) -> list[Task]:
        names = [o["name"] for o in _PICK_OBJECTS]
        return [
            self._task(
                f"pick-{o['name'].replace('_', '-')}",
                f"pick up the {o['colour']} {o['kind']}",
                _PICK_OBJECTS,
                [("lift", o["name"])],
                shuffle=[names],
                arrangements=self.cfg.arrangements,
            )
            for o in _PICK_OBJECTS
        ]


@SUITES.register("simpler-move")
class SimplerMove(_SimplerSuite):
    """SIMPLER-style move near: move one named cube next to another (ManiSkill Panda)."""

    default_max_steps = 110

    def tasks(self) -> list[Task]:
        objs = [
            _obj("red_cube", "cube", "red", (-0.07, -0.13)),
            _obj("blue_cube", "cube", "blue", (-0.07, 0.13)),
            _obj("green_cube", "cube", "green", (0.09, 0.0)),
        ]
        names = [o["name"] for o in objs]
        pairs = [("red", "blue"), ("blue", "green"), ("green", "red"), ("red", "green"), ("blue", "red")]
        return [
            self._task(
                f"move-{a}-near-{b}",
                f"move the {a} cube near the {b} cube",
                objs,
                [("near", f"{a}_cube", f"{b}_cube")],
                shuffle=[names],
                arrangements=self.cfg.arrangements,
            )
            for a, b in pairs
        ]


# In front of the cabinet and to the robot's right, so the drawer fronts face the camera.
_DRAWER_CAMERA = ([-0.3, -0.5, 0.42], [0.02, 0.0, 0.06])


@SUITES.register("simpler-drawer")
class SimplerDrawer(_SimplerSuite):
    """SIMPLER-style drawer: open or close the left or right drawer of a cabinet (ManiSkill Panda)."""

    default_max_steps = 90

    def tasks(self) -> list[Task]:
        closed, opened = (0.0, 0.01), (0.09, 0.12)
        out = []
        for side in ("left", "right"):
            other = "right" if side == "left" else "left"
            for how in ("open", "close"):
                start = {side: closed if how == "open" else opened, other: closed if how == "close" else opened}
                out.append(
                    self._task(
                        f"{how}-{side}-drawer",
                        f"{how} the {side} drawer",
                        [],
                        [("drawer", side, how)],
                        cabinet=True,
                        start_opening=start,
                        camera=_DRAWER_CAMERA,
                    )
                )
        return out
