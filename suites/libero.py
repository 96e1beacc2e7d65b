"""LIBERO-style suites on robosuite: spatial, object, goal and long-horizon tabletop tasks.

The real LIBERO fetches its scene assets from a model hub; these suites rebuild its four axes
from objects robosuite ships (cubes, cylinders, a plate, the can, milk carton, bread and lemon):

- ``libero-spatial``: two identical red cubes; the instruction names which one by place.
- ``libero-object``: six objects whose places are shuffled per initial state; the instruction
  names the one to put on the plate.
- ``libero-goal``: one scene, different goals (place, stack, lift).
- ``libero-long``: two sub-goals chained in one instruction; success needs both at the end.

Places are named as the agent-view camera sees the table ("left" is the image's left; the
"front" is nearer the camera, the "back" nearer the robot). Task specs here are plain data;
the simulator side lives in :mod:`suites.robosuite_sim` and is imported only to make envs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from harness.api.registry import SUITES
from harness.api.specs import Task
from suites.rendering import check_pictures, check_visual_max_faces
from suites.tabletop import TabletopConfig, TabletopSuite

# The colours robosuite_sim.COLOURS defines (kept here as names so no simulator is imported to validate).
PLATE_COLOURS = ("white", "red", "green", "blue", "yellow", "black", "purple", "orange", "pink", "cyan", "brown")


@dataclass
class LiberoConfig(TabletopConfig):
    """Settings of the LIBERO-style suites (cameras default to agentview + eye-in-hand)."""

    fast_render: bool = True  # reflections off, offscreen buffer sized to the image, 512 shadow map
    # Faces of each visual-only mesh in the pictures at most (suites.render_lod: the Panda alone has
    # ~180k); 0: full meshes. Physics and success checks always use the full model. The LIBERO-style
    # suites were measured with full meshes and anti-aliasing, so that stays their default.
    visual_max_faces: int = 0
    antialias: bool = True  # the offscreen buffer's multisampling (MuJoCo's 4 samples); False: none
    # Also the end effector's linear velocity over the last control step (3 more state values): a
    # single frame and pose do not say whether the arm is moving, which a smooth expert's next
    # command depends on.
    proprio_velocity: bool = False
    # False: no renderer and no pictures (observations hold the state only), for checks of the
    # physics, the expert and the success predicates; refused in a run.
    pictures: bool = True
    # How the expert moves (see TabletopExpert): "waypoints" stops above each grasp and release
    # point and then goes straight down; "funnel" descends while it closes in.
    expert: str = "waypoints"
    plate_colour: str = (
        "white"  # a colour of suites.robosuite_sim.COLOURS ("white" on the white table is faint at 64 px)
    )

    def validate(self) -> None:
        from harness.api.errors import UsageError

        super().validate()
        check_visual_max_faces(self.visual_max_faces)
        check_pictures(self.pictures)
        if self.expert not in ("funnel", "waypoints"):
            raise UsageError(f"suite.expert {self.expert!r} is not an expert approach; valid: funnel, waypoints")
        if self.plate_colour not in PLATE_COLOURS:
            raise UsageError(
                f"suite.plate_colour {self.plate_colour!r} is not a colour; valid: {', '.join(PLATE_COLOURS)}"
            )


def _obj(name: str, kind: str, xy: tuple[float, float], colour: str = "white", **extra: Any) -> dict[str, Any]:
    return {"name": name, "kind": kind, "xy": xy, "colour": colour, **extra}


def _plate(xy: tuple[float, float], colour: str = "white") -> dict[str, Any]:
    return _obj("plate", "plate", xy, colour)


class _LiberoSuite(TabletopSuite):
    Config = LiberoConfig
    # OSC_POSE at robosuite's default 20 Hz: position (1 = 5 cm), rotation vector (1 = 0.5 rad),
    # gripper (-1 open, 1 close)
    default_max_steps = 200  # about 1.5x its expert's longest demonstration
    default_cameras = ("agentview", "robot0_eye_in_hand")

    @property
    def expert_version(self) -> str:
        # 2: arm commands rate-limited; 3: phases end on observed state;
        # funnel-2: the funnel approach, closing only centred on the object
        return "tabletop-osc-3" if self.cfg.expert == "waypoints" else "tabletop-funnel-2"

    @property
    def state_dim(self) -> int:
        # + the end-effector's linear velocity with suite.proprio_velocity
        return super().state_dim + (3 if self.cfg.proprio_velocity else 0)

    def make_env(self, task: Task, image_size: int, variant: str | None = None) -> gym.Env:
        from suites.robosuite_sim import RobosuiteTaskEnv

        return RobosuiteTaskEnv(self, task, image_size, variant=variant)

    def expert(self, task: Task):
        from suites.robosuite_sim import TabletopExpert

        return TabletopExpert(self.cfg.expert)

    def _plate(self, xy: tuple[float, float]) -> dict[str, Any]:
        return _plate(xy, self.cfg.plate_colour)

    def source_tasks(self) -> list[Task]:
        # Pretraining tasks shared by the four suites: the same skills (place on a plate, stack,
        # lift) with colours and shapes that no target task uses.
        yc, pc = _obj("yellow_cube", "cube", (0.0, -0.12), "yellow"), _obj("purple_cube", "cube", (0.0, 0.12), "purple")
        oc = _obj("orange_cube", "cube", (-0.08, 0.0), "orange")
        bcyl = _obj("black_cylinder", "cylinder", (0.05, -0.1), "black", size=(0.02, 0.03))
        scene = [yc, pc, oc, self._plate((0.12, 0.1))]
        return [
            self._task(
                "source-yellow-plate", "put the yellow cube on the plate", scene, [("on", "yellow_cube", "plate")]
            ),
            self._task(
                "source-purple-plate", "put the purple cube on the plate", scene, [("on", "purple_cube", "plate")]
            ),
            self._task(
                "source-orange-plate", "put the orange cube on the plate", scene, [("on", "orange_cube", "plate")]
            ),
            self._task(
                "source-stack-yellow-purple",
                "stack the yellow cube on the purple cube",
                scene,
                [("on", "yellow_cube", "purple_cube")],
            ),
            self._task(
                "source-lift-orange", "pick up the orange cube and hold it up", scene, [("lift", "orange_cube")]
            ),
            self._task(
                "source-lift-cylinder",
                "pick up the black cylinder and hold it up",
                [bcyl, yc, self._plate((0.12, 0.1))],
                [("lift", "black_cylinder")],
            ),
        ]


@SUITES.register("libero-spatial")
class LiberoSpatial(_LiberoSuite):
    """LIBERO-style spatial: pick the red cube named by its place and put it on the plate (robosuite Panda).

    Its defaults (measured with ``supervised`` at 100% labels on the validation states, seed 0, 20
    demos per task, 10 episodes per task): the funnel expert (descends while it closes in) instead
    of stop-above-then-down waypoints, a brown plate (a white one on the white table is faint at
    64 px), objects not turned, and 6000 cosine steps (3000: 51.7%, 6000: 65.0%).
    """

    default_max_steps = 160
    shifts = ("cold", "warm")
    # Warm, as simpler-pick's: pretrained on the target's own six tasks on the pretraining robot, the
    # target robot's x/y translation turned by ``suite.target_turn``. The turn was chosen on validation
    # states by this checkpoint's zero-shot (seed 0, 60 episodes): 0 deg (its own robot) 78.3%, 3 deg
    # 65.0%, 4 deg 51.7%, 5 deg 36.7%, 10 deg 20.0%, 15 deg 15.0%. 4 deg keeps it competent and leaves
    # room that 60 evaluation episodes can resolve for few labels to help (docs/headroom.md).
    warm_turn = 4.0
    # Fine-tuning a competent checkpoint wants far fewer steps than the cold target's 6000: at 10%
    # labels (30 trajectories) 6000 steps fit them (loss 0.003) and lose what the checkpoint knew.
    # Chosen as supervised's best at 10% labels on the validation states (seed 0): 375 steps 68.3%,
    # 750 71.7%, 1500 58.3%, 6000 43.3% (zero-shot 51.7%); all labels at 750 steps 93.3%.
    warm_steps = 750
    shift_defaults = {
        "warm": {
            "suite.target_turn": warm_turn,
            "pretrain.demos_per_task": 20,
            "pretrain.steps": 6000,
            "data.demos_per_task": 50,
            "train.steps": warm_steps,
        }
    }
    defaults = {
        "train.steps": 6000,
        "train.schedule": "cosine",
        "data.demos_per_task": 20,
        "suite.expert": "funnel",
        "suite.plate_colour": "brown",
        "suite.object_yaw": 0.0,
    }

    def source_tasks(self) -> list[Task]:
        return self.warm_sources() if self.cfg.shift == "warm" else super().source_tasks()

    def tasks(self) -> list[Task]:
        def two(a: tuple, b: tuple, plate: tuple) -> list[dict]:
            return [_obj("cube_a", "cube", a, "red"), _obj("cube_b", "cube", b, "red"), self._plate(plate)]

        side = two((0.0, -0.15), (0.0, 0.15), (0.12, 0.0))  # cube_a on the left of the image
        depth = two((0.12, 0.0), (-0.1, 0.0), (0.0, 0.17))  # cube_a in front (nearer the camera)
        near = two((0.1, -0.04), (-0.08, 0.16), (0.1, -0.17))  # cube_a next to the plate
        phrase = "pick up the red cube {} and place it on the plate"
        return [
            self._task("left", phrase.format("on the left"), side, [("on", "cube_a", "plate")]),
            self._task("right", phrase.format("on the right"), side, [("on", "cube_b", "plate")]),
            self._task("front", phrase.format("in the front"), depth, [("on", "cube_a", "plate")]),
            self._task("back", phrase.format("at the back"), depth, [("on", "cube_b", "plate")]),
            self._task("next-to-plate", phrase.format("next to the plate"), near, [("on", "cube_a", "plate")]),
            self._task("far-from-plate", phrase.format("far from the plate"), near, [("on", "cube_b", "plate")]),
        ]


_OBJECTS = {  # name -> (kind, colour, how the instruction names it)
    "can": ("can", "white", "the can"),
    "milk": ("milk", "white", "the milk carton"),
    "bread": ("bread", "white", "the bread"),
    "lemon": ("lemon", "white", "the lemon"),
    "red_cube": ("cube", "red", "the red cube"),
    "green_cylinder": ("cylinder", "green", "the green cylinder"),
}
_OBJECT_SLOTS = [(-0.1, -0.17), (-0.1, 0.0), (-0.1, 0.17), (0.06, -0.17), (0.06, 0.17), (0.17, 0.06)]


@SUITES.register("libero-object")
class LiberoObject(_LiberoSuite):
    """LIBERO-style object: put the named one of six shuffled objects on the plate (robosuite Panda)."""

    default_max_steps = 160

    def tasks(self) -> list[Task]:
        scene = [
            _obj(n, kind, xy, colour, **({"size": (0.02, 0.03)} if kind == "cylinder" else {}))
            for (n, (kind, colour, _)), xy in zip(_OBJECTS.items(), _OBJECT_SLOTS)
        ]
        scene.append(self._plate((0.12, -0.03)))
        shuffle = [list(_OBJECTS)]  # which object stands where changes with the initial state
        return [
            self._task(
                n.replace("_", "-"),
                f"pick up {phrase} and place it on the plate",
                scene,
                [("on", n, "plate")],
                shuffle=shuffle,
                jitter=0.015,
            )
            for n, (_, _, phrase) in _OBJECTS.items()
        ]


def _cubes(*colours: str, slots: tuple = ((-0.08, -0.15), (-0.08, 0.15), (0.1, -0.16))) -> list[dict]:
    return [_obj(f"{c}_cube", "cube", xy, c) for c, xy in zip(colours, slots)]


@SUITES.register("libero-goal")
class LiberoGoal(_LiberoSuite):
    """LIBERO-style goal: one scene of three cubes and a plate, different goals (robosuite Panda)."""

    default_max_steps = 160

    def tasks(self) -> list[Task]:
        scene = [*_cubes("red", "green", "blue"), self._plate((0.1, 0.1))]
        return [
            self._task("red-on-plate", "put the red cube on the plate", scene, [("on", "red_cube", "plate")]),
            self._task("green-on-plate", "put the green cube on the plate", scene, [("on", "green_cube", "plate")]),
            self._task(
                "stack-red-on-green", "stack the red cube on the green cube", scene, [("on", "red_cube", "green_cube")]
            ),
            self._task(
                "stack-green-on-blue",
                "stack the green cube on the blue cube",
                scene,
                [("on", "green_cube", "blue_cube")],
            ),
            self._task("lift-blue", "pick up the blue cube and hold it up", scene, [("lift", "blue_cube")]),
        ]


@SUITES.register("libero-long")
class LiberoLong(_LiberoSuite):
    """LIBERO-style long-horizon: two chained sub-goals in one instruction (robosuite Panda)."""

    default_max_steps = 320
    chain_length = 2  # also scored by sub-goals reached in order (average length), beside success

    def tasks(self) -> list[Task]:
        scene = [*_cubes("red", "green", "blue"), self._plate((0.1, 0.1))]
        return [
            self._task(
                "red-plate-green-on-red",
                "put the red cube on the plate and then stack the green cube on it",
                scene,
                [("on", "red_cube", "plate"), ("on", "green_cube", "red_cube")],
            ),
            self._task(
                "blue-plate-red-on-green",
                "put the blue cube on the plate and then stack the red cube on the green cube",
                scene,
                [("on", "blue_cube", "plate"), ("on", "red_cube", "green_cube")],
            ),
            self._task(
                "green-plate-blue-on-red",
                "put the green cube on the plate and then stack the blue cube on the red cube",
                scene,
                [("on", "green_cube", "plate"), ("on", "blue_cube", "red_cube")],
            ),
            self._task(
                "tower-red-green-blue",
                "stack the red cube on the green cube and then the blue cube on the red cube",
                scene,
                [("on", "red_cube", "green_cube"), ("on", "blue_cube", "red_cube")],
            ),
            self._task(
                "green-on-blue-red-plate",
                "stack the green cube on the blue cube and then put the red cube on the plate",
                scene,
                [("on", "green_cube", "blue_cube"), ("on", "red_cube", "plate")],
            ),
        ]
