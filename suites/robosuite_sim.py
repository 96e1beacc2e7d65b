"""robosuite side of the LIBERO-style suites: a tabletop env built from a scene spec, and its expert.

Imported only when an env is made (robosuite is slow to import). The env is a robosuite
``ManipulationEnv`` (Panda, OSC_POSE at 20 Hz, robosuite's own contact and grasp checks)
whose objects, initial layout and goal come from the harness's task spec; a thin gymnasium
wrapper adds the suite contract (init index, instruction, ``is_success``).
"""

from __future__ import annotations

import logging
import math
from typing import Any

import gymnasium as gym
import numpy as np

from harness.api.suite import rate_limited
from suites import render_lod
from suites.layout import gripper_orientation, place, shuffled_slots
from suites.rendering import ensure_mujoco_gl, fast_offscreen, make_current, set_offscreen_samples
from suites.tabletop import TabletopTaskEnv
from suites.variants import PERTURBATIONS, MujocoVariant, variant_rng

ensure_mujoco_gl()
# robosuite warns at import about optional robots and IK packages the harness does not use.
logging.getLogger("robosuite_logs").setLevel(logging.ERROR)

from robosuite.environments.manipulation.manipulation_env import ManipulationEnv  # noqa: E402
from robosuite.models.arenas import TableArena  # noqa: E402
from robosuite.models.objects import BoxObject, BreadObject, CanObject, CylinderObject, LemonObject, MilkObject  # noqa: E402
from robosuite.models.tasks import ManipulationTask  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

logging.getLogger("robosuite_logs").setLevel(logging.ERROR)

TABLE_TOP_Z = 0.8
APPROACHES = ("funnel", "waypoints")  # how TabletopExpert moves between grasp and release
COLOURS = {
    "red": (0.85, 0.15, 0.12, 1.0),
    "green": (0.15, 0.7, 0.2, 1.0),
    "blue": (0.15, 0.3, 0.85, 1.0),
    "yellow": (0.9, 0.8, 0.1, 1.0),
    "black": (0.08, 0.08, 0.08, 1.0),
    "white": (0.92, 0.92, 0.9, 1.0),
    "purple": (0.55, 0.2, 0.7, 1.0),
    "orange": (0.95, 0.5, 0.1, 1.0),
    "pink": (0.95, 0.55, 0.7, 1.0),
    "cyan": (0.2, 0.8, 0.85, 1.0),
    "brown": (0.45, 0.28, 0.12, 1.0),
}
# Extra objects of the ``distractor`` variant: colours and shapes no task names.
DISTRACTORS = (
    {"name": "distractor_cube", "kind": "cube", "colour": "pink", "xy": None, "size": 0.018},
    {"name": "distractor_cylinder", "kind": "cylinder", "colour": "cyan", "xy": None, "size": (0.018, 0.03)},
)


def make_object(spec: dict[str, Any]):
    """A robosuite object from one entry of a scene spec (kind, colour, size, friction)."""
    kind, name = spec["kind"], spec["name"]
    rgba = spec.get("rgba") or COLOURS[spec.get("colour", "red")]
    if kind == "cube":
        s = spec.get("size", 0.021)
        return BoxObject(name=name, size=[s, s, s], rgba=rgba, friction=[1.5, 0.005, 0.0001], density=500)
    if kind == "cylinder":
        r, h = spec.get("size", (0.02, 0.03))
        return CylinderObject(name=name, size=[r, h], rgba=rgba, friction=[1.5, 0.005, 0.0001], density=500)
    if kind == "plate":
        r = spec.get("size", 0.075)
        return CylinderObject(name=name, size=[r, 0.006], rgba=rgba, friction=[1.0, 0.005, 0.0001], density=3000)
    xml_objects = {"can": CanObject, "milk": MilkObject, "bread": BreadObject, "lemon": LemonObject}
    if kind in xml_objects:
        return xml_objects[kind](name=name)
    raise ValueError(f"unknown object kind {kind!r}; valid: cube, cylinder, plate, {', '.join(xml_objects)}")


class TabletopEnv(ManipulationEnv):
    """A Panda at a table with the objects of a scene spec; success is every goal predicate at once.

    Goals are tuples: ``("on", A, B)`` (A rests on B: in contact, above it, within its footprint,
    released) and ``("lift", A)`` (A's bottom 4 cm above the table, as robosuite's Lift).
    """

    def __init__(self, scene: list[dict[str, Any]], goals: list[tuple], **kwargs: Any) -> None:
        self.scene, self.goals = scene, [tuple(g) for g in goals]
        self.table_full_size = (0.8, 0.8, 0.05)
        self.table_offset = np.array((0.0, 0.0, TABLE_TOP_Z))
        self.layout: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        super().__init__(robots="Panda", **kwargs)

    def _load_model(self) -> None:
        super()._load_model()
        robot = self.robots[0].robot_model
        robot.set_base_xpos(robot.base_xpos_offset["table"](self.table_full_size[0]))
        arena = TableArena(table_full_size=self.table_full_size, table_offset=self.table_offset)
        arena.set_origin([0, 0, 0])
        self.objects = {spec["name"]: make_object(spec) for spec in self.scene}
        self.model = ManipulationTask(
            mujoco_arena=arena, mujoco_robots=[robot], mujoco_objects=list(self.objects.values())
        )

    def _setup_references(self) -> None:
        super()._setup_references()
        self.body_ids = {n: self.sim.model.body_name2id(o.root_body) for n, o in self.objects.items()}

    def _reset_internal(self) -> None:
        super()._reset_internal()
        for name, (pos, quat_wxyz) in self.layout.items():
            obj = self.objects[name]
            self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([pos, quat_wxyz]))

    def grasp_width(self, name: str) -> float:
        """The finger opening at which the fingers touch the object (cubes and cylinders; robosuite's
        meshes: their horizontal diameter, capped at 5 cm since a mesh's radius bounds it loosely;
        a close that never gets there ends on the patience count)."""
        spec = next(o for o in self.scene if o["name"] == name)
        if spec["kind"] == "cube":
            return 2 * spec.get("size", 0.021)
        if spec["kind"] == "cylinder":
            return 2 * spec.get("size", (0.02, 0.03))[0]
        return min(2 * float(self.objects[name].horizontal_radius), 0.05)

    def resting_z(self, name: str) -> float:
        """Height of an object's origin when it stands on the table."""
        return TABLE_TOP_Z - float(self.objects[name].bottom_offset[2]) + 0.001

    def pos(self, name: str) -> np.ndarray:
        return np.array(self.sim.data.body_xpos[self.body_ids[name]])

    def yaw(self, name: str) -> float:
        w, x, y, z = self.sim.data.body_xquat[self.body_ids[name]]
        return float(Rotation.from_quat([x, y, z, w]).as_euler("xyz")[2])

    def grasped(self, name: str) -> bool:
        return bool(self._check_grasp(gripper=self.robots[0].gripper, object_geoms=self.objects[name]))

    def goal_holds(self, goal: tuple) -> bool:
        kind = goal[0]
        if kind == "lift":
            obj = self.objects[goal[1]]
            return bool(self.pos(goal[1])[2] + obj.bottom_offset[2] > TABLE_TOP_Z + 0.04)
        if kind == "on":
            a, b = goal[1], goal[2]
            pa, pb = self.pos(a), self.pos(b)
            inside = np.linalg.norm(pa[:2] - pb[:2]) < float(self.objects[b].horizontal_radius)
            above = pa[2] > pb[2]
            touching = self.check_contact(self.objects[a], self.objects[b])
            return bool(inside and above and touching and not self.grasped(a))
        raise ValueError(f"unknown goal {kind!r}; valid: on, lift")

    def reward(self, action=None) -> float:
        return float(self._check_success())

    def _check_success(self) -> bool:
        return all(self.goal_holds(g) for g in self.goals)


def _controller_config() -> dict[str, Any]:
    from robosuite.controllers import load_composite_controller_config

    return load_composite_controller_config(robot="Panda")  # BASIC with OSC_POSE deltas in the base frame


class RobosuiteTaskEnv(TabletopTaskEnv):
    """Gymnasium env of one LIBERO-style task over :class:`TabletopEnv`."""

    def __init__(self, suite, task, image_size: int, variant: str | None = None) -> None:
        super().__init__(suite, task, image_size, variant)
        self.chain: list[dict] = task.params.get("chain", [])  # sub-tasks with their own instructions
        self.completed = 0  # goals reached in order (sub-tasks of a chain)
        scene = [dict(o) for o in task.params["scene"]]
        if variant == "distractor":  # objects no task of any LIBERO-style suite names
            scene += [dict(o) for o in DISTRACTORS]
        pictures = suite.cfg.pictures
        if not pictures:  # no renderer: observations hold the state only (checks, not runs)
            self.cameras = ()
            self.observation_space["images"] = gym.spaces.Dict({})
        self.rs = TabletopEnv(
            scene=scene,
            goals=[c["goal"] for c in task.params["chain"]] if "chain" in task.params else task.params["goals"],
            controller_configs=_controller_config(),
            initialization_noise=None,
            use_camera_obs=pictures,
            has_renderer=False,
            has_offscreen_renderer=pictures,
            camera_names=list(suite.cameras()),
            camera_heights=image_size,
            camera_widths=image_size,
            control_freq=int(suite.control_hz),
            horizon=10**6,
            ignore_done=True,
            hard_reset=False,  # a hard reset rebuilds the model and GL context: 2-7 s instead of 0.2-1 s
            renderer="mujoco",
        )
        if pictures:
            self._render_setup()
        self.perturb = self._perturbation(task) if variant in PERTURBATIONS else None
        self.raw_obs: dict[str, Any] = {}
        self._sub_t = 0
        self._velocity = np.zeros(3)  # end-effector linear velocity over the last control step (m/s)
        self._last_pos = np.zeros(3)

    def _render_setup(self) -> None:
        # Anti-aliasing and coarse meshes are their own settings, honoured with or without fast_render.
        cfg, sim = self.suite.cfg, self.rs.sim
        samples = None if cfg.antialias else 0
        if cfg.fast_render:
            fast_offscreen(sim, self.image_size, multisamples=samples)
        elif samples is not None:
            set_offscreen_samples(sim, samples)
        if cfg.visual_max_faces:  # after: the twin's context takes these settings
            render_lod.attach(sim, self.rs.model.get_xml(), cfg.visual_max_faces)

    def _perturbation(self, task) -> MujocoVariant:
        sim = self.rs.sim
        geoms = lambda obj: [sim.model.geom_name2id(g) for g in [*obj.contact_geoms, *obj.visual_geoms]]  # noqa: E731
        task_objects = task.params["scene"]
        shaded = [g for o in task_objects for g in geoms(self.rs.objects[o["name"]])]
        resizable = [
            g for o in task_objects if o["kind"] in ("cube", "cylinder") for g in geoms(self.rs.objects[o["name"]])
        ]
        return MujocoVariant(
            sim.model._model,
            self.variant,
            object_geoms=shaded,
            resizable_geoms=resizable,
            cameras=[sim.model.camera_name2id(c) for c in self.cameras],
        )

    def _make_current(self) -> None:
        if self.cameras:  # no GL context without pictures
            make_current(self.rs.sim)

    def _obs(self, raw: dict[str, Any]) -> dict[str, Any]:
        self.raw_obs = raw
        # robosuite renders in OpenGL convention (bottom row first): flip to the usual top-down image.
        images = {c: np.ascontiguousarray(raw[f"{c}_image"][::-1]) for c in self.cameras}
        quat = raw["robot0_eef_quat"]  # xyzw
        parts = [raw["robot0_eef_pos"], gripper_orientation(quat), raw["robot0_gripper_qpos"]]
        if self.suite.cfg.proprio_velocity:
            parts.append(self._velocity)
        return {"images": images, "state": np.concatenate(parts).astype(np.float32)}

    def sample_layout(self, rng: np.random.Generator) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Object poses of one initial state: the task's slots (optionally shuffled) plus jitter."""
        params = self.task.params
        slots = shuffled_slots(params["scene"], params.get("shuffle", []), rng, params.get("arrangements", "all"))
        scene = [*params["scene"], *(DISTRACTORS if self.variant == "distractor" else [])]
        jitter = float(params.get("jitter", 0.02))
        layout = {}
        taken: list[np.ndarray] = []
        for o in scene:
            n = o["name"]
            # A distractor goes anywhere on the table clear of every object placed so far.
            xy = place(n, slots, rng, jitter, ([-0.2, -0.25], [0.22, 0.25]), taken, gap=0.09)
            limit = self.suite.cfg.object_yaw
            yaw = rng.uniform(-limit, limit) if o["kind"] != "plate" else 0.0
            z = self.rs.resting_z(n)
            quat = Rotation.from_euler("z", yaw).as_quat()  # xyzw
            layout[n] = (np.array([xy[0], xy[1], z]), np.array([quat[3], quat[0], quat[1], quat[2]]))
        return layout

    def _reset_sim(self, seed: int, rng: np.random.Generator) -> dict[str, Any]:
        self.rs.layout = self.sample_layout(rng)
        if self.perturb is not None:
            self.perturb.apply(variant_rng(seed, self.variant))
        self._make_current()
        raw = self.rs.reset()
        self._sub_t = self.completed = 0
        self._set_instruction()
        self._velocity, self._last_pos = np.zeros(3), np.array(raw["robot0_eef_pos"], np.float64)
        return self._obs(raw)

    def _info(self) -> dict[str, Any]:
        return {**super()._info(), "completed": self.completed}

    def _set_instruction(self) -> None:
        if self.chain:  # CALVIN's protocol: the instruction of the sub-task in progress
            self.instruction = self.chain[min(self.completed, len(self.chain) - 1)]["instruction"]

    def is_success(self) -> bool:
        if self.chain:
            return self.completed == len(self.chain)
        return bool(self.rs._check_success())

    def _advance_goals(self) -> None:
        """Goals reached in order so far (``completed``): a chain moves to its next instruction
        only when the current sub-task holds; a multi-goal task counts its sub-goals the same way."""
        goals = self.rs.goals
        while self.completed < len(goals) and self.rs.goal_holds(goals[self.completed]):
            self.completed += 1
            self._sub_t = 0
            if self.chain:
                self._set_instruction()
                break  # one sub-task per step: the next one starts from this state

    def _step_sim(self, action: np.ndarray) -> dict[str, Any]:
        self._make_current()
        raw, _, _, _ = self.rs.step(action)
        self._sub_t += 1
        pos = np.array(raw["robot0_eef_pos"], np.float64)
        self._velocity, self._last_pos = (pos - self._last_pos) * self.suite.control_hz, pos
        self._advance_goals()
        return self._obs(raw)

    def _truncated(self) -> bool:
        # A chain ends at the first sub-task that runs out of its steps (CALVIN); any episode at its limit.
        out_of_steps = bool(self.chain) and self._sub_t >= self.task.params["subtask_steps"]
        return super()._truncated() or out_of_steps

    def render(self) -> np.ndarray:
        return self._obs(self.raw_obs)["images"][self.cameras[0]] if self.raw_obs and self.cameras else None

    def close(self) -> None:
        rs = getattr(self, "rs", None)
        if rs is not None:
            # MuJoCo frees a render context's GL objects (framebuffers, textures) by id in whichever
            # GL context is current: closing this env while another env's context is current deleted
            # *that* env's buffers, and it rendered stale or blank frames from then on (every eval
            # that rebuilt an env for the next task in a process holding other envs).
            self._make_current()
            rs.close()
            self.rs = None


class TabletopExpert:
    """Scripted OSC_POSE expert: for each goal in order, grasp the object from above and place or lift it.

    Privileged access to object poses; the gripper keeps its initial downward orientation and turns
    its yaw to the object's (cubes are symmetric every 90 deg). Two ways to move (``approach``):

    - ``waypoints``: above the object, down to grasp height, close, lift, above the destination,
      down to release height, open, retreat. Each move starts when the last one arrives, so the
      command jumps at every switch (hover, then straight down) on a condition a policy must guess
      from a picture.
    - ``funnel``: reach, close, transport, open, retreat, where reach and transport descend while they
      close in (the target height above the grasp or release point grows with the horizontal distance
      to it, and a transport moves sideways only as far as it has lifted). The command is then a
      continuous function of where the gripper is, as a teleoperator's diagonal approach is, and the
      only switches left are the gripper's.
    """

    pos_gain = 12.0  # action units per metre of error (OSC scales an action of 1 to 5 cm)
    rot_gain = 3.0
    max_change = 0.2  # per step and dimension of the arm's command (the gripper stays open/closed)
    open_width = 0.07  # finger opening (m) that counts as open again
    grip_margin = 0.004  # closed: the opening within this of the object's width
    grip_patience = 15  # steps a close or open may take (an object of unknown width)
    funnel_slope = 3.0  # funnel: metres of height above the goal point per metre of horizontal distance
    grasp_xy_tol = 0.004  # funnel: horizontal distance (m) to the grasp point at which the gripper closes
    lift_clear = 0.06  # funnel: height (m) above the grasp at which a transport moves sideways at full speed

    def __init__(self, approach: str = "waypoints") -> None:
        if approach not in APPROACHES:
            raise ValueError(f"unknown expert approach {approach!r}; valid: {', '.join(APPROACHES)}")
        self.approach = approach

    def reset(self, env: gym.Env) -> None:
        self.goal_i, self.phase, self.count = 0, self._order(("on",))[0], 0
        self.arm: np.ndarray | None = None
        self.target_quat: Rotation | None = None
        self.yaw = 0.0

    def _order(self, goal: tuple) -> list[str]:
        if self.approach == "funnel":
            return ["reach", "close"] + (["transport", "open", "retreat"] if goal[0] == "on" else ["lift"])
        return ["above", "down", "close", "lift"] + (["carry", "place", "open", "retreat"] if goal[0] == "on" else [])

    def _funnel(self, eef: np.ndarray, point: np.ndarray, height: float) -> np.ndarray:
        """``point`` raised by ``funnel_slope`` times the gripper's horizontal distance to it (at most ``height``)."""
        d = float(np.linalg.norm(eef[:2] - point[:2]))
        return np.array([point[0], point[1], point[2] + min(height, self.funnel_slope * d)])

    def _waypoint(self, rs: TabletopEnv, goal: tuple, eef: np.ndarray) -> tuple[np.ndarray, float]:
        obj = goal[1]
        p = rs.pos(obj)
        half = float(rs.objects[obj].top_offset[2])
        grasp_z = p[2] + max(half - 0.025, 0.0)
        if self.phase == "reach":
            return self._funnel(eef, np.array([p[0], p[1], grasp_z]), 0.12), -1.0
        if self.phase in ("above", "down", "close"):
            xy = self.grasp_xy if self.phase != "above" else p[:2]
            z = {
                "above": p[2] + 0.12,
                "down": grasp_z,
                "close": self.grasp_z if self.approach == "funnel" else grasp_z,
            }[self.phase]
            return np.array([xy[0], xy[1], z]), (-1.0 if self.phase != "close" else 1.0)
        if self.phase == "lift":
            return np.array([self.grasp_xy[0], self.grasp_xy[1], TABLE_TOP_Z + 0.2]), 1.0
        dest = goal[2]
        q = rs.pos(dest)
        dest_top = q[2] + float(rs.objects[dest].top_offset[2])
        carry_z = max(TABLE_TOP_Z + 0.2, dest_top + 0.12)
        # Release with the object's bottom just above the destination's top.
        release_z = dest_top - float(rs.objects[obj].bottom_offset[2]) + 0.012 + (self.ee_minus_obj)
        if self.phase == "transport":
            target = self._funnel(eef, np.array([q[0], q[1], release_z]), carry_z - release_z)
            # Sideways only as far as the object is lifted clear of what stands around it.
            clear = float(np.clip((eef[2] - self.grasp_z) / self.lift_clear, 0.0, 1.0))
            target[:2] = eef[:2] + clear * (target[:2] - eef[:2])
            return target, 1.0
        if self.phase == "carry":
            return np.array([q[0], q[1], carry_z]), 1.0
        if self.phase == "place":
            return np.array([q[0], q[1], release_z]), 1.0
        if self.phase == "open":
            return np.array([q[0], q[1], release_z]), -1.0
        return np.array([q[0], q[1], carry_z]), -1.0  # retreat

    def act(self, env: gym.Env, obs: dict[str, Any]) -> np.ndarray:
        genv = env.unwrapped
        rs: TabletopEnv = genv.rs
        raw = genv.raw_obs
        eef = np.asarray(raw["robot0_eef_pos"], np.float64)
        cur = Rotation.from_quat(raw["robot0_eef_quat"])
        if self.target_quat is None:
            self.down = cur
        if self.goal_i >= len(rs.goals):
            return np.zeros(7)
        goal = rs.goals[self.goal_i]
        if self.phase in ("above", "reach"):  # track the object until the grasp
            self.grasp_xy = rs.pos(goal[1])[:2]
            if rs.objects[goal[1]].__class__.__name__ in ("BoxObject",):
                yaw = rs.yaw(goal[1])
                self.yaw = (yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4
            else:
                self.yaw = 0.0
            self.target_quat = Rotation.from_euler("z", self.yaw) * self.down
        target, grip = self._waypoint(rs, goal, eef)
        err = target - eef
        rot_err = (self.target_quat * cur.inv()).as_rotvec()
        self.count += 1
        tol = 0.01 if self.phase in ("down", "place", "reach", "transport") else 0.02
        width = float(obs["state"][6] - obs["state"][7])  # the two finger joints (state[6:8]): the gripper's opening
        # Every phase ends on what the policy observes (see SimplerExpert), never on a step count.
        if self.phase == "close":
            done = width <= rs.grasp_width(goal[1]) + self.grip_margin or self.count > self.grip_patience
        elif self.phase == "open":
            done = width >= self.open_width or self.count > self.grip_patience
        else:  # a stuck waypoint moves on after 80 steps; the demo is discarded if the task fails
            # A reach closes only centred on the object (an off-centre grasp drops it on the diagonal lift).
            aligned = self.phase != "reach" or (
                float(np.linalg.norm(rot_err)) < 0.05 and float(np.linalg.norm(err[:2])) < self.grasp_xy_tol
            )
            done = bool(np.linalg.norm(err) < tol) and aligned or self.count > 80
        if done:
            self._advance(rs, goal, eef)
        arm = np.concatenate([np.clip(self.pos_gain * err, -1.0, 1.0), np.clip(self.rot_gain * rot_err, -1.0, 1.0)])
        self.arm = rate_limited(self.arm, arm, self.max_change)
        command = np.concatenate([self.arm, [grip]])
        # a turned target robot (suite.target_turn) is handed the policy's action that moves it so
        return command if genv.action_map.is_identity else genv.action_map.to_policy(command)

    def _advance(self, rs: TabletopEnv, goal: tuple, eef: np.ndarray) -> None:
        order = self._order(goal)
        if self.phase == "reach":
            self.grasp_xy, self.grasp_z = eef[:2].copy(), float(eef[2])
        if self.phase == "close":
            self.ee_minus_obj = float(eef[2] - rs.pos(goal[1])[2])
        i = order.index(self.phase)
        self.count = 0
        if i + 1 < len(order):
            self.phase = order[i + 1]
        elif goal[0] != "lift":
            self.goal_i, self.phase = self.goal_i + 1, order[0]
