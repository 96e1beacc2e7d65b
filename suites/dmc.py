"""dm-control suites: language-conditioned reacher and point-mass, rendered from MuJoCo.

The env is a thin gymnasium wrapper over dm_control's own ``Physics`` and ``Task`` classes
rather than shimmy's bridge: the harness must place the target per language task and restore
exact initial states from an index, which the bridged ``dm_env`` interface does not expose.
Success is the dm_control task's own reward check (finger / mass inside the target).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from harness.api.registry import SUITES
from harness.api.specs import ActionSpec, ObsSpec, Task
from harness.api.suite import EMBODIMENTS, ActionMap, Suite, SuiteConfig, episode_seed
from suites.rendering import check_pictures, ensure_mujoco_gl
from suites.variants import PERTURBATIONS, MujocoVariant, distractor_xml, variant_rng

_DIRECTIONS = {  # name -> (angle range in degrees, measured counter-clockwise from +x)
    "upper right": (20.0, 70.0),
    "upper left": (110.0, 160.0),
    "lower left": (200.0, 250.0),
    "lower right": (290.0, 340.0),
}


_SOURCE_DIRECTIONS = {  # pretraining tasks, between the target quadrants
    "top": (80.0, 100.0),
    "left side": (170.0, 190.0),
    "bottom": (260.0, 280.0),
    "right side": (-10.0, 10.0),
}


@dataclass
class DMCConfig(SuiteConfig):
    """Settings of the dm-control suites."""

    fast_render: bool = True  # offscreen buffer sized to the image and small shadow map
    # How far the targets lie from pretraining: "cold" (the target tasks on the robot
    # ``embodiment`` names) or "warm" (the target tasks on the pretraining robot, from a stronger
    # pretraining: see the suite's ``shift_defaults``).
    shift: str = "cold"
    # The robot the cold target tasks run on: "rewired" (its actuators read the action dimensions
    # in another order and sign: see the suite's ``rewiring``) or "source" (the pretraining robot).
    embodiment: str = "rewired"
    # The target robot's actuators are this many times as strong as the pretraining robot's ...
    target_gain: float = 1.0
    # ... and its first two commands are turned by this many degrees (90: the rewiring, on the
    # pretraining robot's wiring).
    target_turn: float = 0.0
    # False: no rendering and no pictures (observations hold the state only), for checks of the
    # physics, the expert and the success condition; refused in a run.
    pictures: bool = True

    def validate(self) -> None:
        check_pictures(self.pictures)
        if self.embodiment not in EMBODIMENTS:
            from harness.api.errors import UsageError

            raise UsageError(f"unknown suite.embodiment {self.embodiment!r}; valid: {', '.join(EMBODIMENTS)}")
        if not 0.1 <= self.target_gain <= 10.0:
            from harness.api.errors import UsageError

            raise UsageError(f"suite.target_gain {self.target_gain:g} must be in [0.1, 10]")
        if not -180.0 <= self.target_turn <= 180.0:
            from harness.api.errors import UsageError

            raise UsageError(f"suite.target_turn {self.target_turn:g} must be in [-180, 180] degrees")


class _DMCEnv(gym.Env):
    """Gymnasium env around one dm_control physics + task, one language task."""

    metadata = {"render_modes": ["rgb_array"]}
    render_mode = "rgb_array"

    def __init__(self, suite: _DMCSuite, task: Task, image_size: int, variant: str | None = None) -> None:
        ensure_mujoco_gl()
        suite.check_variant(variant)
        self.suite, self.task, self.image_size, self.variant = suite, task, image_size, variant
        self.instruction = task.instruction
        self.physics, self.dmc_task = suite._load(task, distractors=suite.distractors if variant == "distractor" else 0)
        if suite.cfg.fast_render:
            # The default 640x480 offscreen buffer and 2048 shadow map dominate a 64 px render.
            self.physics.model.vis.global_.offwidth = max(image_size, 16)
            self.physics.model.vis.global_.offheight = max(image_size, 16)
            self.physics.model.vis.quality.shadowsize = 512
        self.cameras = suite.cameras() if suite.cfg.pictures else ()  # () renders nothing
        self.perturb = None
        if variant in PERTURBATIONS:
            model, named = self.physics.model, self.physics.named.model
            ids = lambda names, kind: [model.name2id(n, kind) for n in names]  # noqa: E731
            self.perturb = MujocoVariant(
                model.ptr,
                variant,
                object_geoms=ids(suite.object_geoms, "geom"),
                cameras=ids(self.cameras, "camera"),
                distractor_geoms=[model.name2id(f"distractor_{i}", "geom") for i in range(suite.distractors)]
                if variant == "distractor"
                else [],
                distractor_region=suite.distractor_region,
            )
            del named
        self.max_episode_steps = task.max_episode_steps
        state_dim = suite.obs_spec(image_size).state_dim
        self.observation_space = gym.spaces.Dict(
            {
                "images": gym.spaces.Dict(
                    {c: gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8) for c in self.cameras}
                ),
                "state": gym.spaces.Box(-np.inf, np.inf, (state_dim,), np.float32),
            }
        )
        spec = suite.action_spec()
        self.action_space = gym.spaces.Box(np.array(spec.low, np.float32), np.array(spec.high, np.float32))
        self.action_map = suite.action_map(task)
        self._t = 0
        self._held = 0  # consecutive steps the success condition has held
        self._cams: dict[str, Any] = {}  # camera name -> dm_control Camera, made at its first frame

    def switch_task(self, task: Task) -> bool:
        """Play another task of the suite from the next reset on: every task shares the physics
        model (a task only places the target and reads its action map), so no new simulator or
        GL context (~0.3 s) is needed. A reset sets everything a task owns."""
        if not self.suite.tasks_share_model or task.id not in {
            t.id for t in (*self.suite.tasks(), *self.suite.source_tasks())
        }:
            return False
        self.task, self.instruction, self.max_episode_steps = task, task.instruction, task.max_episode_steps
        self.action_map = self.suite.action_map(task)
        return True

    def _camera(self, name: str):
        # physics.render builds a Camera (and its mjvScene) on every call; one kept per camera renders
        # the same pixels without that allocation. Its render() returns a reused buffer: copy it.
        if name not in self._cams:
            from dm_control.mujoco.engine import Camera

            self._cams[name] = Camera(self.physics, self.image_size, self.image_size, camera_id=name)
        return self._cams[name]

    def _obs(self) -> dict[str, Any]:
        images = {c: self._camera(c).render().copy() for c in self.cameras}
        return {"images": images, "state": self.suite._state(self.physics).astype(np.float32)}

    def is_success(self) -> bool:
        return self._held >= self.suite.success_hold

    def _update_success(self) -> None:
        now = bool(self.suite._success(self.physics, self.dmc_task, self.task))
        self._held = self._held + 1 if now else 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        s = episode_seed(self.suite.name, self.task.id, seed, options)
        super().reset(seed=s)
        rng = np.random.default_rng(s)
        if self.perturb is not None:
            self.perturb.apply(variant_rng(s, self.variant))
        with self.physics.reset_context():
            self.suite._initialize(self.physics, self.dmc_task, self.task, rng)
        self._t = 0
        self._held = 0
        self._update_success()
        return self._obs(), {"is_success": self.is_success(), "instruction": self.instruction, "init_seed": s}

    def step(self, action: np.ndarray):
        action = np.clip(np.asarray(action, np.float64), self.action_space.low, self.action_space.high)
        self.physics.set_control(self.action_map.to_robot(action))
        self.physics.step()
        self._t += 1
        self._update_success()
        success = self.is_success()
        reward = float(self.dmc_task.get_reward(self.physics))
        truncated = self._t >= self.max_episode_steps and not success
        return self._obs(), reward, success, truncated, {"is_success": success, "instruction": self.instruction}

    def render(self) -> np.ndarray | None:
        if not self.cameras:
            return None
        return self.physics.render(self.image_size, self.image_size, camera_id=self.cameras[0])

    def close(self) -> None:
        physics = getattr(self, "physics", None)
        if physics is not None:
            self._cams.clear()
            physics.free()  # release the GL context now, not at interpreter exit
            self.physics = None


class _DMCSuite(Suite):
    Config = DMCConfig
    control_hz = 50.0  # both tasks step physics at 0.02 s per action
    default_max_steps = 100  # about 2x its expert's longest demonstration
    default_cameras = ("fixed",)
    perturbations = PERTURBATIONS  # its env implements them all
    success_hold = 1  # steps the task's success condition must hold in a row
    # Every task loads the same physics model (_load ignores the task; reset places what a task
    # owns), so an env switches task in place (_DMCEnv.switch_task). False for a suite that does not.
    tasks_share_model = True
    # The adaptation recipe chosen on validation states with supervised cells (README: Headroom):
    # every method adapts 3000 steps with a cosine-decayed learning rate.
    defaults = {"train.steps": 3000, "train.schedule": "cosine"}

    # The target robot's actuator interface under ``embodiment="rewired"`` (None: not rewirable).
    rewiring: ActionMap | None = None
    target_only_fields = ("embodiment", "shift", "target_gain", "target_turn")

    def action_map(self, task: Task) -> ActionMap:
        """The actuator interface ``task`` runs on: source tasks always on the pretraining robot,
        warm targets too."""
        dim = self.action_spec().dim
        if task.id in {t.id for t in self.source_tasks()}:
            return ActionMap.identity(dim)
        same = self.cfg.shift == "warm" or self.cfg.embodiment == "source" or self.rewiring is None
        wiring = ActionMap.identity(dim) if same else self.rewiring
        if self.cfg.target_turn != 0.0:
            if dim < 2:
                from harness.api.errors import UsageError

                raise UsageError(f"suite.target_turn needs two actuators; suite {self.name} has {dim}")
            wiring = wiring.turned(self.cfg.target_turn)
        return wiring if self.cfg.target_gain == 1.0 else wiring.scaled(self.cfg.target_gain)

    def protocol(self) -> dict[str, Any]:
        return {
            **super().protocol(),
            "shift": self.cfg.shift,
            "embodiment": "source" if self.cfg.shift == "warm" else self.cfg.embodiment,
            "target_gain": self.cfg.target_gain,
            "target_turn": self.cfg.target_turn,
            "rewiring": None if self.rewiring is None else {"perm": self.rewiring.perm, "signs": self.rewiring.signs},
        }

    def make_env(self, task: Task, image_size: int, variant: str | None = None) -> gym.Env:
        return _DMCEnv(self, task, image_size, variant)

    # Robustness variants: geoms whose shade may change, visual-only distractor spheres and where.
    object_geoms: tuple[str, ...] = ()
    distractors = 3
    distractor_size = 0.015
    distractor_region: tuple[tuple[float, float], ...] = ((-0.25, 0.25), (-0.25, 0.25), (0.02, 0.02))

    def _physics(self, module, distractors: int):
        """The domain's physics from its own XML, with ``distractors`` visual-only spheres added."""
        xml, assets = module.get_model_and_assets()
        if distractors:
            extra = distractor_xml(distractors, self.distractor_size).encode()
            xml = xml.replace(b"</worldbody>", extra + b"</worldbody>", 1)
        return module.Physics.from_xml_string(xml, assets)

    # Simulator-specific hooks.
    def _load(self, task: Task, distractors: int = 0):  # pragma: no cover - abstract
        raise NotImplementedError

    def _state(self, physics) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _initialize(self, physics, dmc_task, task: Task, rng: np.random.Generator) -> None:  # pragma: no cover
        raise NotImplementedError

    def _success(self, physics, dmc_task, task: Task) -> bool:  # pragma: no cover
        raise NotImplementedError


# ----------------------------------------------------------------------------------------------
# Reacher
@dataclass
class ReacherConfig(DMCConfig):
    """Reacher settings: the target radius (dm_control: easy 0.05, hard 0.015)."""

    target_size: float = 0.05


_L1, _L2 = 0.12, 0.12  # shoulder->wrist and wrist->finger lengths in reacher.xml


@SUITES.register("dmc-reacher")
class ReacherSuite(_DMCSuite):
    """dm-control reacher: reach the target named by direction and distance (2 joint torques)."""

    expert_version = "reacher-minjerk-3"
    default_max_steps = 80  # the expert needs at most ~50 steps
    distances = {"close to the base": (0.07, 0.12), "far from the base": (0.15, 0.20)}
    Config = ReacherConfig
    # Rewired target arm: the first action dimension drives the wrist, the second the shoulder, reversed.
    rewiring = ActionMap(perm=(1, 0), signs=(-1.0, 1.0))
    # 20 demonstrations per task: all labels reach 59% on validation states against 52% with 10.
    defaults = {**_DMCSuite.defaults, "data.demos_per_task": 20}
    # Warm: the target tasks on the pretraining robot, chosen on validation states (seed 0; README,
    # "Headroom"). Zero-shot with 10 source demonstrations per task 27.5%, 15 36.3%, 20 47.5% (1000
    # pretraining steps; 20 and 2000 steps 52.5%, 30 and 4000 55.0%). With 20 target demonstrations per
    # task 10% labels (2 per task) fell below zero-shot (27.5% from 36.3%; from the 52.5% checkpoint
    # 37.5%, 33.8% at lr 1e-4); with 50, the paper's count (5 labelled per task), 52.5%, all labels 72.5%.
    # On evaluation states (3 seeds) 50 gave zero-shot 41.2%, 10% labels 42.9% (51.2 / 33.8 / 43.8: five
    # labels per task were too few to beat the checkpoint reliably), all 77.5%: regime mid. 100 per task
    # (10 labelled at 10%) is the recipe measured since.
    shifts = ("cold", "warm")
    shift_defaults = {"warm": {"pretrain.demos_per_task": 15, "data.demos_per_task": 100}}

    def _tasks(self, directions: dict[str, tuple[float, float]], prefix: str = "") -> list[Task]:
        out = []
        for direction, angles in directions.items():
            for distance, (r0, r1) in self.distances.items():
                tid = f"{prefix}{direction.replace(' ', '-')}-{distance.split()[0]}"
                out.append(
                    Task(
                        tid,
                        f"reach the target at the {direction}, {distance}",
                        self.max_steps,
                        {"angle_deg": angles, "radius": (r0, r1)},
                    )
                )
        return out

    def tasks(self) -> list[Task]:
        return self._tasks(_DIRECTIONS)

    def source_tasks(self) -> list[Task]:
        # Straight directions between the target quadrants: same arm, same words for distance.
        return self._tasks(_SOURCE_DIRECTIONS, prefix="source-")

    def action_spec(self) -> ActionSpec:
        return ActionSpec(2, (-1.0, -1.0), (1.0, 1.0))

    def obs_spec(self, image_size: int) -> ObsSpec:
        return ObsSpec(self.cameras(), image_size, 6)

    object_geoms = ("arm", "hand", "finger", "target")  # shade only: the target's size defines success

    def _load(self, task: Task, distractors: int = 0):
        from dm_control.suite import reacher

        physics = self._physics(reacher, distractors)
        return physics, reacher.Reacher(target_size=self.cfg.target_size, random=0)

    def _state(self, physics) -> np.ndarray:
        # Proprio only (joint angles as sin/cos, velocities): where the target is must be seen.
        q, v = physics.data.qpos[:2], physics.data.qvel[:2]
        return np.concatenate([np.sin(q), np.cos(q), v])

    def _initialize(self, physics, dmc_task, task: Task, rng: np.random.Generator) -> None:
        physics.named.model.geom_size["target", 0] = self.cfg.target_size
        a0, a1 = task.params["angle_deg"]
        angle = math.radians(rng.uniform(a0, a1))
        radius = rng.uniform(*task.params["radius"])
        physics.named.model.geom_pos["target", "x"] = radius * math.cos(angle)
        physics.named.model.geom_pos["target", "y"] = radius * math.sin(angle)
        tx, ty = radius * math.cos(angle), radius * math.sin(angle)
        while True:  # an initial state that already solves the task measures nothing: redraw it
            q1, q2 = rng.uniform(-math.pi, math.pi), rng.uniform(-2.5, 2.5)
            fx = _L1 * math.cos(q1) + _L2 * math.cos(q1 + q2)
            fy = _L1 * math.sin(q1) + _L2 * math.sin(q1 + q2)
            if math.hypot(fx - tx, fy - ty) > self.cfg.target_size + 0.05:
                break
        physics.named.data.qpos["shoulder"] = q1
        physics.named.data.qpos["wrist"] = q2
        physics.data.qvel[:] = 0.0

    def _success(self, physics, dmc_task, task: Task) -> bool:
        return dmc_task.get_reward(physics) >= 1.0

    def expert(self, task: Task) -> ReacherExpert:
        return ReacherExpert()


@dataclass
class ReacherHardConfig(ReacherConfig):
    """Reacher settings with dm_control's hard target radius."""

    target_size: float = 0.015


@SUITES.register("dmc-reacher-hard")
class ReacherHardSuite(ReacherSuite):
    """dm-control reacher, hard: the same language tasks with dm_control's small (1.5 cm) target."""

    Config = ReacherHardConfig


class ReacherExpert:
    """Analytic two-link inverse kinematics to the target, a minimum-jerk joint trajectory there,
    tracked by a PD controller: smooth, rarely saturated torques, as a person's demonstration.

    (A plain PD on the goal with high gains saturates both torques on most steps and flips the
    wrist's sign from step to step; mean |a_t - a_t-1| 0.86 against this expert's 0.07.)
    """

    kp, kd = 2.0, 0.2
    max_speed = 0.05  # rad per step of the reference at its fastest joint, on average
    min_steps = 25  # the reference's shortest duration

    def reset(self, env: gym.Env) -> None:
        self._goal: np.ndarray | None = None
        self._t = 0

    def _solve(self, physics) -> np.ndarray:
        x, y = physics.named.model.geom_pos["target", ["x", "y"]]
        d2 = min(x * x + y * y, (_L1 + _L2 - 1e-4) ** 2)
        c2 = np.clip((d2 - _L1**2 - _L2**2) / (2 * _L1 * _L2), -1.0, 1.0)
        q_now = physics.data.qpos[:2].copy()
        best = None
        for sign in (1.0, -1.0):  # both elbow branches; take the one closer to the current pose
            q2 = sign * math.acos(c2)
            q1 = math.atan2(y, x) - math.atan2(_L2 * math.sin(q2), _L1 + _L2 * math.cos(q2))
            goal = np.array([q1, q2])
            err = np.abs(_joint_error(goal, q_now)).sum()
            if abs(q2) < math.radians(158) and (best is None or err < best[0]):
                best = (err, goal)
        return best[1]

    def act(self, env: gym.Env, obs: dict[str, Any]) -> np.ndarray:
        physics = env.unwrapped.physics
        q, v = physics.data.qpos[:2].copy(), physics.data.qvel[:2].copy()
        if self._goal is None:
            self._goal = self._solve(physics)
            self._q0, self._dq = q, _joint_error(self._goal, q)
            self._steps = max(self.min_steps, float(np.abs(self._dq).max()) / self.max_speed)
        self._t += 1
        tau = min(self._t / self._steps, 1.0)
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5  # minimum-jerk profile
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / (self._steps * physics.model.opt.timestep)
        err = _joint_error(self._q0 + self._dq * s, q)
        command = np.clip(self.kp * err + self.kd * (self._dq * ds - v), -1.0, 1.0)
        return env.unwrapped.action_map.to_policy(command)


def _joint_error(goal: np.ndarray, q: np.ndarray) -> np.ndarray:
    # The shoulder turns freely (wrap the error); the wrist is limited to +-160 deg (do not).
    err = goal - q
    err[0] = (err[0] + np.pi) % (2 * np.pi) - np.pi
    return err


# ----------------------------------------------------------------------------------------------
# Point mass
_POINT_TARGETS = {
    "top left corner": (-0.15, 0.15),
    "top right corner": (0.15, 0.15),
    "bottom left corner": (-0.15, -0.15),
    "bottom right corner": (0.15, -0.15),
    "centre": (0.0, 0.0),
}


_SOURCE_POINT_TARGETS = {
    "top edge": (0.0, 0.2),
    "bottom edge": (0.0, -0.2),
    "left edge": (-0.2, 0.0),
    "right edge": (0.2, 0.0),
}


@SUITES.register("dmc-point-mass")
class PointMassSuite(_DMCSuite):
    """dm-control point_mass: move the ball into the target named by its place (2 forces)."""

    expert_version = "pointmass-pd-1"
    default_max_steps = 200  # the expert needs at most ~100 steps
    target_size = 0.03
    # Rewired target robot: its motor frame is turned by 90 degrees (x reads -a_y, y reads a_x).
    rewiring = ActionMap(perm=(1, 0), signs=(-1.0, 1.0))

    def tasks(self) -> list[Task]:
        return [
            Task(
                place.replace(" corner", "").replace(" ", "-"),
                f"move the ball to the target in the {place}",
                self.max_steps,
                {"target": xy},
            )
            for place, xy in _POINT_TARGETS.items()
        ]

    def source_tasks(self) -> list[Task]:
        return [
            Task(
                f"source-{place.replace(' ', '-')}",
                f"move the ball to the target at the {place}",
                self.max_steps,
                {"target": xy},
            )
            for place, xy in _SOURCE_POINT_TARGETS.items()
        ]

    def action_spec(self) -> ActionSpec:
        return ActionSpec(2, (-1.0, -1.0), (1.0, 1.0))

    def obs_spec(self, image_size: int) -> ObsSpec:
        return ObsSpec(self.cameras(), image_size, 4)

    object_geoms = ("pointmass", "target")

    def _load(self, task: Task, distractors: int = 0):
        from dm_control.suite import point_mass

        physics = self._physics(point_mass, distractors)
        return physics, point_mass.PointMass(randomize_gains=False, random=0)

    def _state(self, physics) -> np.ndarray:
        return np.concatenate([physics.data.qpos[:2], physics.data.qvel[:2]])

    def _initialize(self, physics, dmc_task, task: Task, rng: np.random.Generator) -> None:
        physics.named.model.geom_size["target", 0] = self.target_size
        tx, ty = task.params["target"]
        physics.named.model.geom_pos["target", "x"] = tx
        physics.named.model.geom_pos["target", "y"] = ty
        while True:  # start 0.08-0.2 from the target, inside the arena
            q = rng.uniform(-0.27, 0.27, size=2)
            if 0.08 < math.hypot(q[0] - tx, q[1] - ty) < 0.2:
                break
        physics.data.qpos[:2] = q
        physics.data.qvel[:] = 0.0

    def _success(self, physics, dmc_task, task: Task) -> bool:
        return physics.mass_to_target_dist() <= physics.named.model.geom_size["target", 0]

    def expert(self, task: Task) -> PointMassExpert:
        return PointMassExpert()


class PointMassExpert:
    """PD control of the ball towards the target."""

    kp, kd = 100.0, 10.0

    def reset(self, env: gym.Env) -> None:
        pass

    def act(self, env: gym.Env, obs: dict[str, Any]) -> np.ndarray:
        physics = env.unwrapped.physics
        target = physics.named.model.geom_pos["target", ["x", "y"]]
        err = target - physics.data.qpos[:2]
        command = np.clip(self.kp * err - self.kd * physics.data.qvel[:2], -1.0, 1.0)
        return env.unwrapped.action_map.to_policy(command)


# ----------------------------------------------------------------------------------------------
# Cartpole
_CART_TARGETS = {"far left": -1.0, "left": -0.5, "centre": 0.0, "right": 0.5, "far right": 1.0}
_SOURCE_CART_TARGETS = {
    "slightly to the left": -0.25,
    "slightly to the right": 0.25,
    "near the left end": -1.4,
    "near the right end": 1.4,
}


@SUITES.register("dmc-cartpole")
class CartpoleSuite(_DMCSuite):
    """dm-control cartpole: keep the pole upright while moving the cart to the named place (1 force)."""

    expert_version = "cartpole-lqr-1"
    rewiring = ActionMap(perm=(0,), signs=(-1.0,))  # rewired target cart: its motor's polarity reversed
    control_hz = 100.0  # cartpole steps physics at 0.01 s per action
    default_max_steps = 450  # the expert needed at most 359 steps in 45 episodes
    success_hold = 25  # dm_control's sparse balance reward, held for a quarter second

    def _tasks(self, targets: dict[str, float], prefix: str, template: str) -> list[Task]:
        return [
            Task(f"{prefix}{place.replace(' ', '-')}", template.format(place), self.max_steps, {"x": x})
            for place, x in targets.items()
        ]

    def tasks(self) -> list[Task]:
        return self._tasks(_CART_TARGETS, "", "balance the pole with the cart at the {}")

    def source_tasks(self) -> list[Task]:
        return self._tasks(_SOURCE_CART_TARGETS, "source-", "balance the pole with the cart {}")

    def action_spec(self) -> ActionSpec:
        return ActionSpec(1, (-1.0,), (1.0,))

    def obs_spec(self, image_size: int) -> ObsSpec:
        return ObsSpec(self.cameras(), image_size, 5)

    object_geoms = ("cart", "pole_1")
    distractor_size = 0.08
    distractor_region = ((-1.6, 1.6), (0.6, 0.6), (0.4, 2.0))  # behind the rail, in the camera's view

    def _load(self, task: Task, distractors: int = 0):
        from dm_control.suite import cartpole

        physics = self._physics(cartpole, distractors)
        return physics, cartpole.Balance(swing_up=False, sparse=True, random=0)

    def _state(self, physics) -> np.ndarray:
        # Cart position, pole angle as cos/sin, both velocities: where to go must be read from words.
        return np.concatenate(
            [[physics.cart_position()], physics.named.data.xmat[2, ["zz", "xz"]], physics.data.qvel[:2]]
        )

    def _initialize(self, physics, dmc_task, task: Task, rng: np.random.Generator) -> None:
        while True:  # start at least 0.45 m from the target: the cart must travel
            x0 = rng.uniform(-1.5, 1.5)
            if abs(x0 - task.params["x"]) > 0.45:
                break
        physics.named.data.qpos["slider"] = x0
        physics.named.data.qpos["hinge_1"] = rng.uniform(-0.03, 0.03)
        physics.data.qvel[:] = rng.normal(0.0, 0.01, physics.model.nv)

    def _success(self, physics, dmc_task, task: Task) -> bool:
        # dm_control's sparse balance check (cart within 0.25, pole cosine above 0.995), about the target.
        cart_ok = abs(physics.cart_position() - task.params["x"]) < 0.25
        return bool(cart_ok and physics.pole_angle_cosine()[0] > 0.995)

    def expert(self, task: Task) -> CartpoleExpert:
        return CartpoleExpert(task.params["x"])


class CartpoleExpert:
    """LQR about the upright pose, linearised by MuJoCo's finite differences; the cart's reference
    walks towards the target at a bounded speed so the saturated force never loses the pole."""

    ref_speed = 0.6  # m/s

    def __init__(self, target: float) -> None:
        self.target = target

    def reset(self, env: gym.Env) -> None:
        physics = env.unwrapped.physics
        self.dt = physics.model.opt.timestep
        self.gain = _cartpole_lqr(physics)
        self.ref = float(physics.cart_position())

    def act(self, env: gym.Env, obs: dict[str, Any]) -> np.ndarray:
        physics = env.unwrapped.physics
        step = self.ref_speed * self.dt
        move = float(np.clip(self.target - self.ref, -step, step))
        self.ref += move
        q, v = physics.data.qpos[:2].copy(), physics.data.qvel[:2].copy()
        q[1] = (q[1] + np.pi) % (2 * np.pi) - np.pi
        err = np.concatenate([q - [self.ref, 0.0], v - [move / self.dt, 0.0]])
        return env.unwrapped.action_map.to_policy(np.clip(-self.gain @ err, -1.0, 1.0))


def _cartpole_lqr(physics) -> np.ndarray:
    import copy

    import mujoco
    from scipy.linalg import solve_discrete_are

    model = copy.copy(physics.model.ptr)
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER  # finite differences do not support RK4
    data = mujoco.MjData(model)
    data.qpos[:] = 0.0
    data.qvel[:] = 0.0
    data.ctrl[:] = 0.0
    mujoco.mj_forward(model, data)
    nv, nu = model.nv, model.nu
    a = np.zeros((2 * nv, 2 * nv))
    b = np.zeros((2 * nv, nu))
    mujoco.mjd_transitionFD(model, data, 1e-6, True, a, b, None, None)
    q = np.diag([10.0, 50.0, 1.0, 5.0])
    r = np.eye(nu) * 1.0
    p = solve_discrete_are(a, b, q, r)
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
