"""The real LIBERO benchmark as harness suites: LIBERO's own tasks, scenes, language, BDDL success
predicates and official initial states, offline (see :mod:`suites.libero_compat` for the install).

``libero-real-spatial``, ``-object``, ``-goal`` and ``-10`` are LIBERO's Spatial, Object, Goal and
Long (LIBERO-10) suites: 10 tasks each, evaluated on the 50 official initial states per task (as
LIBERO's protocol, paired across methods), with LIBERO's per-suite episode limits. Demonstrations
and validation episodes start from fresh placements LIBERO's samplers draw (the human demos are a
hub download), disjoint from the evaluation states. Listing tasks reads LIBERO's task map as data:
no simulator is loaded until an env is made.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym

from harness.api.registry import SUITES
from harness.api.specs import Task
from harness.api.suite import SuiteConfig
from suites.rendering import check_pictures, check_visual_max_faces
from suites.tabletop import TabletopSuite


@dataclass
class LiberoRealConfig(SuiteConfig):
    """Settings of the real LIBERO suites."""

    fast_render: bool = True  # reflections and multisampling off, offscreen buffer sized to the image, 512 shadow map
    # Faces of each visual-only mesh in the rendered pictures at most (suites.render_lod); 0: LIBERO's
    # full meshes. Physics and success checks always use the full model.
    visual_max_faces: int = 1000
    settle_steps: int = 10  # no-op steps after a reset while objects come to rest (LIBERO's evaluations wait 10)
    # False: no renderer and no pictures (observations hold the state only), for checks of the physics
    # and the success predicates: an env builds ~3x faster without its GL context and meshes.
    pictures: bool = True

    def validate(self) -> None:
        from harness.api.errors import UsageError

        check_visual_max_faces(self.visual_max_faces)
        if self.settle_steps < 0:
            raise UsageError(f"suite.settle_steps {self.settle_steps} must be >= 0")
        check_pictures(self.pictures)


# Pretraining's source tasks: LIBERO-90 tasks (disjoint from the four evaluated suites) whose skill
# the expert has, one pick-and-place goal (BDDL ``On``/``In``), in the scenes of the suite's kind:
# black bowls onto plates in kitchen scenes for Spatial, grocery items into the basket in the floor
# scenes for Object; Goal and 10 (kitchen and floor scenes both) pretrain on the two together.
SPATIAL_SOURCES = (
    "KITCHEN_SCENE1_put_the_black_bowl_on_the_plate",
    "KITCHEN_SCENE2_put_the_black_bowl_at_the_back_on_the_plate",
    "KITCHEN_SCENE2_put_the_black_bowl_at_the_front_on_the_plate",
    "KITCHEN_SCENE2_put_the_middle_black_bowl_on_the_plate",
    "KITCHEN_SCENE5_put_the_black_bowl_on_the_plate",
    "KITCHEN_SCENE2_stack_the_black_bowl_at_the_front_on_the_black_bowl_in_the_middle",
)
OBJECT_SOURCES = (
    "LIVING_ROOM_SCENE1_pick_up_the_alphabet_soup_and_put_it_in_the_basket",
    "LIVING_ROOM_SCENE1_pick_up_the_cream_cheese_box_and_put_it_in_the_basket",
    "LIVING_ROOM_SCENE1_pick_up_the_ketchup_and_put_it_in_the_basket",
    "LIVING_ROOM_SCENE1_pick_up_the_tomato_sauce_and_put_it_in_the_basket",
    "LIVING_ROOM_SCENE2_pick_up_the_alphabet_soup_and_put_it_in_the_basket",
    "LIVING_ROOM_SCENE2_pick_up_the_butter_and_put_it_in_the_basket",
    "LIVING_ROOM_SCENE2_pick_up_the_milk_and_put_it_in_the_basket",
    "LIVING_ROOM_SCENE2_pick_up_the_orange_juice_and_put_it_in_the_basket",
    "LIVING_ROOM_SCENE2_pick_up_the_tomato_sauce_and_put_it_in_the_basket",
)


class _LiberoRealSuite(TabletopSuite):
    Config = LiberoRealConfig
    folder = ""  # LIBERO's suite folder (libero_spatial, ...)
    real_libero = True  # `harness list` marks the suite as the real benchmark
    # Perturbations of LIBERO's own scene through model fields; `object` and `distractor` would recolour
    # or add LIBERO's assets (its BDDL and meshes), which the harness leaves as the benchmark has them.
    perturbations = ("lighting", "camera")
    default_cameras = ("agentview", "robot0_eye_in_hand")
    # 3: half-open retry of a blocked descent; multi-atom goals; 4: an object's region through its
    # site, a plate pushed onto a table region, a knob turned on
    expert_version = "libero-real-pickplace-4"
    # 2: no multisampling; 3: fresh placements by a soft reset with the fixtures put back (a hard
    # reset drew a drawer's opening once more per model build LIBERO had done in that env)
    observation_version = "libero-real-3"

    def tasks(self) -> list[Task]:
        from suites import libero_compat

        return [
            Task(name, libero_compat.language(name), self.max_steps, {"folder": self.folder, "name": name})
            for name in libero_compat.task_map()[self.folder]
        ]

    sources: tuple[str, ...] = ()  # LIBERO-90 task names pretraining rolls

    def source_tasks(self) -> list[Task]:
        from suites import libero_compat

        return [
            Task(name, libero_compat.language(name), self.max_steps, {"folder": "libero_90", "name": name})
            for name in self.sources
        ]

    def make_env(self, task: Task, image_size: int, variant: str | None = None) -> gym.Env:
        from suites.libero_real_sim import LiberoRealEnv

        return LiberoRealEnv(self, task, image_size, variant)

    def expert(self, task: Task):
        from suites.libero_real_sim import LiberoPickPlaceExpert

        return LiberoPickPlaceExpert(task)


@SUITES.register("libero-real-spatial")
class LiberoRealSpatial(_LiberoRealSuite):
    """Real LIBERO-Spatial: the black bowl named by its place goes on the plate (LIBERO's 10 tasks, official states)."""

    folder = "libero_spatial"
    default_max_steps = 220  # LIBERO's episode limits per suite, as its evaluations use them
    sources = SPATIAL_SOURCES


@SUITES.register("libero-real-object")
class LiberoRealObject(_LiberoRealSuite):
    """Real LIBERO-Object: the named grocery item goes in the basket (LIBERO's 10 tasks, official states)."""

    folder = "libero_object"
    default_max_steps = 280
    sources = OBJECT_SOURCES


@SUITES.register("libero-real-goal")
class LiberoRealGoal(_LiberoRealSuite):
    """Real LIBERO-Goal: one kitchen scene, ten goals (LIBERO's 10 tasks, official states)."""

    folder = "libero_goal"
    default_max_steps = 300
    # 5: drawers opened and closed (Spatial and Object have no open or close goal: they keep 4's demos)
    expert_version = "libero-real-pickplace-5"
    sources = SPATIAL_SOURCES + OBJECT_SOURCES


@SUITES.register("libero-real-10")
class LiberoReal10(_LiberoRealSuite):
    """Real LIBERO-10 (Long): two-step tasks across LIBERO's scenes (LIBERO's 10 tasks, official states)."""

    folder = "libero_10"
    default_max_steps = 520
    expert_version = "libero-real-pickplace-5"  # as Goal's
    sources = SPATIAL_SOURCES + OBJECT_SOURCES
