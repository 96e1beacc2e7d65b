"""ManiSkill/SAPIEN side of the SIMPLER-style suites: a primitive-built tabletop env and its expert.

Imported only when an env is made. SIMPLER's scenes (Bridge, Google robot) and ManiSkill's YCB
and cabinet assets need downloads, so the scene is built from ManiSkill's primitive builders: a
table (ManiSkill's TableSceneBuilder), coloured cubes and cylinders, and a two-drawer cabinet made
of boxes as a SAPIEN articulation with prismatic joints. Physics runs on the CPU backend; images
render through Mesa's lavapipe Vulkan driver (see :func:`ensure_vulkan`).
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from harness.api.errors import HarnessError
from harness.api.suite import rate_limited
from suites.layout import gripper_orientation, place, shuffled_slots
from suites.tabletop import TabletopTaskEnv
from suites.variants import PERTURBATIONS, variant_rng


def ensure_vulkan() -> None:
    """Select the project's lavapipe ICD when the user chose none (SAPIEN needs Vulkan even on a CPU)."""
    if os.environ.get("VK_ICD_FILENAMES"):
        return
    candidates = [
        Path(sys.prefix) / "lavapipe" / "lvp_icd.json",
        Path(__file__).resolve().parent.parent / ".venv" / "lavapipe" / "lvp_icd.json",
    ]
    for icd in candidates:
        if icd.exists():
            os.environ["VK_ICD_FILENAMES"] = str(icd)
            return
    raise HarnessError(
        "no Vulkan driver for SAPIEN: run `bash scripts/fetch_lavapipe.sh .venv/lavapipe` (scripts/setup.sh does) "
        "or set VK_ICD_FILENAMES to an ICD json"
    )


ensure_vulkan()
os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")  # never ask on stdin; every asset here is built

import sapien  # noqa: E402
import torch  # noqa: E402
from mani_skill.envs.sapien_env import BaseEnv  # noqa: E402
from mani_skill.sensors.camera import CameraConfig  # noqa: E402
from mani_skill.utils import sapien_utils  # noqa: E402
from mani_skill.utils.building import actors  # noqa: E402
from mani_skill.utils.scene_builder.table import TableSceneBuilder  # noqa: E402
from mani_skill.utils.structs.pose import Pose  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

COLOURS = {
    "red": (0.85, 0.12, 0.1, 1.0),
    "green": (0.12, 0.65, 0.18, 1.0),
    "blue": (0.12, 0.28, 0.85, 1.0),
    "yellow": (0.92, 0.8, 0.1, 1.0),
    "purple": (0.55, 0.2, 0.7, 1.0),
    "orange": (0.95, 0.48, 0.08, 1.0),
    "wood": (0.55, 0.38, 0.22, 1.0),
    "pink": (0.95, 0.55, 0.7, 1.0),
    "cyan": (0.2, 0.8, 0.85, 1.0),
}
# Extra objects of the ``distractor`` variant: colours no task names.
DISTRACTORS = (
    {"name": "distractor_cube", "kind": "cube", "colour": "pink", "xy": None, "size": 0.018},
    {"name": "distractor_cylinder", "kind": "cylinder", "colour": "cyan", "xy": None, "size": (0.016, 0.03)},
)
DRAWER_TRAVEL = 0.12  # metres a drawer slides out
CABINET_X = 0.12  # cabinet centre; drawers open towards the robot (-x)
DRAWER_Y = {"left": -0.085, "right": 0.085}  # side by side, as the camera sees them (left is -y)
DRAWER_Z = 0.065  # drawer centre height above the table
KNOB_OUT = 0.05  # knob centre in front of the drawer's front face


def _build_cabinet(scene, name: str):
    """A fixed, low cabinet of boxes with a left and a right drawer on prismatic joints (sliding along -x).

    Side by side rather than stacked: the hand (10 cm tall above the fingertips) grasps a knob
    from above, which a drawer above it would block.
    """
    wood = sapien.render.RenderMaterial(base_color=COLOURS["wood"], roughness=0.7)
    knob = sapien.render.RenderMaterial(base_color=(0.1, 0.1, 0.1, 1.0), roughness=0.4)
    front = sapien.render.RenderMaterial(base_color=(0.82, 0.72, 0.55, 1.0), roughness=0.6)
    b = scene.create_articulation_builder()
    body = b.create_link_builder(parent=None)
    body.set_name("cabinet")
    d, w, h, t = 0.12, 0.17, 0.13, 0.008  # half depth, half width, height, wall half thickness
    walls = [
        ([0, 0, h], [d, w, t]),  # top
        ([0, 0, t], [d, w, t]),  # floor
        ([d - t, 0, h / 2], [t, w, h / 2]),  # back
        ([0, w - t, h / 2], [d, t, h / 2]),  # sides
        ([0, -w + t, h / 2], [d, t, h / 2]),
        ([0, 0, h / 2], [d, t, h / 2]),  # divider between the drawers
    ]
    for pos, half in walls:
        body.add_box_collision(sapien.Pose(pos), half)
        body.add_box_visual(sapien.Pose(pos), half, material=wood)
    for side, y in DRAWER_Y.items():
        drawer = b.create_link_builder(body)
        drawer.set_name(f"{side}_drawer")
        dd, dw, dh = d - 2 * t, 0.07, 0.04
        parts = [
            ([-dd, 0, 0], [t, dw + 0.006, dh + 0.01], front),  # front panel
            ([0, 0, -dh + t], [dd, dw, t], wood),  # drawer floor
            ([dd - t, 0, 0], [t, dw, dh - 0.01], wood),  # drawer back
        ]
        for pos, half, mat in parts:
            drawer.add_box_collision(sapien.Pose(pos), half)
            drawer.add_box_visual(sapien.Pose(pos), half, material=mat)
        # The knob: a post the fingers pinch from above (they close along y).
        kx = -dd - t - KNOB_OUT
        drawer.add_box_collision(sapien.Pose([kx + 0.025, 0, 0]), [0.025, 0.006, 0.006])  # stem
        drawer.add_box_visual(sapien.Pose([kx + 0.025, 0, 0]), [0.025, 0.006, 0.006], material=knob)
        drawer.add_box_collision(sapien.Pose([kx, 0, 0]), [0.012, 0.012, 0.015])
        drawer.add_box_visual(sapien.Pose([kx, 0, 0]), [0.012, 0.012, 0.015], material=knob)
        drawer.set_joint_name(f"{side}_joint")
        drawer.set_joint_properties(
            type="prismatic",
            limits=[[0.0, DRAWER_TRAVEL]],
            # Turned half a circle about z: the joint's +x (opening) points at the robot (-x).
            pose_in_parent=sapien.Pose([0, y, DRAWER_Z], [0, 0, 0, 1]),
            pose_in_child=sapien.Pose(q=[0, 0, 0, 1]),
            friction=0.05,
            damping=5.0,
        )
    return b.build(name, fix_root_link=True)


CAMERAS = ("base_camera", "hand_camera")
HAND_CAMERA_P = [0.0465, -0.02, 0.036]  # panda_v3.urdf's camera_link in the panda_hand frame
HAND_CAMERA_Q = [0.0, 0.7071068, 0.0, 0.7071068]  # wxyz: the camera's +x along the hand's +z


class SimplerSceneEnv(BaseEnv):
    """A Panda at a table with primitive objects (and optionally a two-drawer cabinet).

    Goals: ``("lift", A)`` (A grasped and 5 cm above its resting height), ``("near", A, B)`` (A
    released on the table within 6 cm of B, centre to centre, as SIMPLER's move-near),
    ``("drawer", side, "open"|"close")`` (the drawer's joint past 80% / within 15% of travel).
    """

    SUPPORTED_ROBOTS = ["panda"]

    def __init__(
        self,
        *args,
        scene_spec: dict[str, Any],
        camera_size: int = 64,
        cameras: tuple[str, ...] = ("base_camera",),
        **kwargs: Any,
    ) -> None:
        self.spec = scene_spec
        self.camera_size = camera_size
        unknown = set(cameras) - set(CAMERAS)
        if unknown:
            raise ValueError(f"unknown camera(s) {', '.join(sorted(unknown))}; valid: {', '.join(CAMERAS)}")
        self.camera_names = tuple(cameras)
        self.layout: dict[str, Any] = {}
        super().__init__(*args, robot_uids="panda", **kwargs)

    @property
    def _default_sensor_configs(self):
        eye, target = self.spec.get("camera", ([0.3, 0.0, 0.45], [-0.06, 0.0, 0.06]))
        pose = sapien_utils.look_at(eye=eye, target=target)
        out = [CameraConfig("base_camera", pose, self.camera_size, self.camera_size, np.pi / 3.2, 0.01, 100)]
        if "hand_camera" in self.camera_names:
            # Where panda_wristcam's RealSense sits on the hand, looking along the fingers.
            out.append(
                CameraConfig(
                    "hand_camera",
                    sapien.Pose(HAND_CAMERA_P, HAND_CAMERA_Q),
                    self.camera_size,
                    self.camera_size,
                    np.pi / 2,
                    0.01,
                    100,
                    mount=self.agent.robot.links_map["panda_hand"],
                )
            )
        return [c for c in out if c.uid in self.camera_names]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[0.45, 0.35, 0.55], target=[-0.05, 0.0, 0.05])
        return CameraConfig("render_camera", pose, 256, 256, 1.0, 0.01, 100)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=[-0.615, 0, 0]))

    def _load_lighting(self, options: dict):
        super()._load_lighting(options)
        # Kept for the lighting variant, which rescales them per episode.
        self.lights = [
            (comp, np.array(comp.color, np.float64))
            for sub in self.scene.sub_scenes
            for e in sub.entities
            if e.name == "directional_light"
            for comp in [e.find_component_by_type(sapien.render.RenderDirectionalLightComponent)]
            if comp is not None
        ]

    def _materials(self, name: str) -> list:
        parts = []
        for obj in self.objects[name]._objs:
            body = obj.find_component_by_type(sapien.render.RenderBodyComponent)
            for shape in body.render_shapes if body is not None else []:
                parts += [part.material for part in shape.parts]
        return parts

    def apply_variant(self, variant: str, rng: np.random.Generator) -> None:
        """This episode's perturbation (lighting, object shade, camera pose); distractors are objects."""
        if not hasattr(self, "_base"):
            self._base = {
                "colours": {n: [np.array(m.base_color) for m in self._materials(n)] for n in self.objects},
                "camera": self._sensors["base_camera"].camera.local_pose,
            }
        base = self._base
        if variant == "lighting":
            scale, tint = rng.uniform(0.35, 1.7), rng.uniform(0.75, 1.25, 3)
            for comp, colour in self.lights:
                comp.color = list(np.clip(colour * scale * tint, 0, None))
            self.scene.set_ambient_light(list(np.clip(0.3 * scale * tint, 0, 1)))
        elif variant == "object":
            for n, colours in base["colours"].items():
                if n.startswith("distractor"):
                    continue
                shade = rng.uniform(0.6, 1.4)
                for m, c in zip(self._materials(n), colours):
                    m.set_base_color([*np.clip(c[:3] * shade, 0, 1), c[3]])
        elif variant == "camera":
            pose = base["camera"]
            shift = rng.normal(size=3)
            p = np.array(pose.p) + 0.04 * np.linalg.norm(pose.p) * shift / np.linalg.norm(shift)
            turn = Rotation.from_rotvec(rng.normal(size=3) / np.sqrt(3) * np.radians(rng.uniform(-3, 3)))
            w, x, y, z = pose.q
            q = (turn * Rotation.from_quat([x, y, z, w])).as_quat()
            self._sensors["base_camera"].camera.set_local_pose(sapien.Pose(p, [q[3], q[0], q[1], q[2]]))

    def _load_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(self, robot_init_qpos_noise=0.0)
        self.table_scene.build()
        self.objects, self.half_height, self.grasp_width = {}, {}, {}
        for o in self.spec["objects"]:
            colour = COLOURS[o["colour"]]
            if o["kind"] == "cube":
                hs = o.get("size", 0.02)
                actor = actors.build_cube(
                    self.scene, half_size=hs, color=colour, name=o["name"], initial_pose=sapien.Pose(p=[0, 0, hs])
                )
                self.half_height[o["name"]] = hs
                self.grasp_width[o["name"]] = 2 * hs
            elif o["kind"] == "cylinder":
                r, hl = o.get("size", (0.018, 0.035))
                # ManiSkill's cylinder axis is x: stand it up with a quarter turn about y.
                actor = actors.build_cylinder(
                    self.scene,
                    radius=r,
                    half_length=hl,
                    color=colour,
                    name=o["name"],
                    initial_pose=sapien.Pose(p=[0, 0, hl], q=[0.7071068, 0, 0.7071068, 0]),
                )
                self.half_height[o["name"]] = hl
                self.grasp_width[o["name"]] = 2 * r
            else:
                raise ValueError(f"unknown object kind {o['kind']!r}; valid: cube, cylinder")
            self.objects[o["name"]] = actor
        self.cabinet = _build_cabinet(self.scene, "cabinet") if self.spec.get("cabinet") else None

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            self.table_scene.initialize(env_idx)
            for name, (x, y, yaw) in self.layout.get("objects", {}).items():
                z = self.half_height[name]
                quat = Rotation.from_euler("z", yaw).as_quat()  # xyzw
                q = [quat[3], quat[0], quat[1], quat[2]]
                kind = next(o["kind"] for o in self.spec["objects"] if o["name"] == name)
                if kind == "cylinder":
                    q = (Rotation.from_euler("z", yaw) * Rotation.from_euler("y", math.pi / 2)).as_quat()
                    q = [q[3], q[0], q[1], q[2]]
                self.objects[name].set_pose(Pose.create_from_pq(torch.tensor([[x, y, z]]), torch.tensor([q])))
            if self.cabinet is not None:
                cx, cy = self.layout.get("cabinet_xy", (CABINET_X, 0.0))
                self.cabinet.set_pose(Pose.create_from_pq(torch.tensor([[cx, cy, 0.0]])))
                opening = torch.tensor([self.layout.get("drawers", [0.0, 0.0])], dtype=torch.float32)
                self.cabinet.set_qpos(opening)
                self.cabinet.set_qvel(torch.zeros_like(opening))

    def _get_obs_extra(self, info: dict):
        return {"tcp_pose": self.agent.tcp_pose.raw_pose}

    def obj_pos(self, name: str) -> np.ndarray:
        return self.objects[name].pose.p[0].cpu().numpy().astype(np.float64)

    def drawer_opening(self, side: str) -> float:
        joint = next(j for j in self.cabinet.active_joints if j.name == f"{side}_joint")
        return float(self.cabinet.qpos[0, self.cabinet.active_joints.index(joint)])

    def knob_pos(self, side: str) -> np.ndarray:
        link = next(lk for lk in self.cabinet.links if lk.name == f"{side}_drawer")
        p = link.pose.p[0].cpu().numpy().astype(np.float64)
        return p + np.array([-(0.12 - 2 * 0.008) - 0.008 - KNOB_OUT, 0.0, 0.0])

    def goal_holds(self, goal: tuple) -> bool:
        kind = goal[0]
        if kind == "lift":
            a = goal[1]
            grasped = bool(self.agent.is_grasping(self.objects[a])[0])
            return grasped and self.obj_pos(a)[2] > self.half_height[a] + 0.05
        if kind == "near":
            a, b = goal[1], goal[2]
            pa, pb = self.obj_pos(a), self.obj_pos(b)
            released = not bool(self.agent.is_grasping(self.objects[a])[0])
            on_table = pa[2] < self.half_height[a] + 0.01
            return released and on_table and float(np.linalg.norm(pa[:2] - pb[:2])) < 0.06
        if kind == "drawer":
            q = self.drawer_opening(goal[1])
            return q > 0.8 * DRAWER_TRAVEL if goal[2] == "open" else q < 0.15 * DRAWER_TRAVEL
        raise ValueError(f"unknown goal {kind!r}; valid: lift, near, drawer")

    def evaluate(self):
        ok = all(self.goal_holds(tuple(g)) for g in self.spec["goals"])
        return {"success": torch.tensor([ok])}

    def compute_dense_reward(self, obs, action, info):
        return info["success"].float()

    def compute_normalized_dense_reward(self, obs, action, info):
        return info["success"].float()


class ManiSkillTaskEnv(TabletopTaskEnv):
    """Gymnasium env of one SIMPLER-style task over :class:`SimplerSceneEnv` (one env, CPU physics)."""

    action_dtype = np.float32

    def __init__(self, suite, task, image_size: int, variant: str | None = None) -> None:
        super().__init__(suite, task, image_size, variant)
        objects = [*task.params["objects"], *(DISTRACTORS if variant == "distractor" else [])]
        spec = {"objects": objects, "goals": task.params["goals"], "cabinet": task.params.get("cabinet", False)}
        if "camera" in task.params:
            spec["camera"] = task.params["camera"]
        self.ms = SimplerSceneEnv(
            scene_spec=spec,
            camera_size=image_size,
            cameras=self.cameras,
            obs_mode="rgb",
            control_mode="pd_ee_delta_pose",
            sim_backend="physx_cpu",
            render_backend="sapien_cpu",
            num_envs=1,
            render_mode=None,
        )
        self.tcp = np.zeros(7)

    def _obs(self, raw: dict[str, Any]) -> dict[str, Any]:
        images = {c: raw["sensor_data"][c]["rgb"][0].cpu().numpy().astype(np.uint8) for c in self.cameras}
        tcp = raw["extra"]["tcp_pose"][0].cpu().numpy().astype(np.float64)  # p (3), q wxyz (4)
        self.tcp = tcp
        rotvec = gripper_orientation([tcp[4], tcp[5], tcp[6], tcp[3]])
        fingers = raw["agent"]["qpos"][0, -2:].cpu().numpy()
        return {"images": images, "state": np.concatenate([tcp[:3], rotvec, fingers]).astype(np.float32)}

    def sample_layout(self, rng: np.random.Generator) -> dict[str, Any]:
        p = self.task.params
        slots = shuffled_slots(p["objects"], p.get("shuffle", []), rng, p.get("arrangements", "all"))
        jitter = float(p.get("jitter", 0.02))
        layout: dict[str, Any] = {"objects": {}}
        # A distractor goes anywhere clear of what is placed (and, with a cabinet, of its front).
        taken = [np.array([CABINET_X - 0.2, y]) for y in (-0.1, 0.0, 0.1)] if p.get("cabinet") else []
        region = ([-0.25, -0.3], [-0.05, 0.3]) if p.get("cabinet") else ([-0.15, -0.22], [0.15, 0.22])
        limit = self.suite.cfg.object_yaw
        for o in self.ms.spec["objects"]:
            xy = place(o["name"], slots, rng, jitter, region, taken, gap=0.08)
            layout["objects"][o["name"]] = (float(xy[0]), float(xy[1]), float(rng.uniform(-limit, limit)))
        if p.get("cabinet"):
            layout["cabinet_xy"] = (CABINET_X + rng.uniform(-0.015, 0.015), rng.uniform(-0.03, 0.03))
            layout["drawers"] = [float(rng.uniform(*p["start_opening"][side])) for side in DRAWER_Y]
        return layout

    def _reset_sim(self, seed: int, rng: np.random.Generator) -> dict[str, Any]:
        self.ms.layout = self.sample_layout(rng)
        if self.variant in PERTURBATIONS and self.variant != "distractor":
            self.ms.apply_variant(self.variant, variant_rng(seed, self.variant))
        raw, _ = self.ms.reset(seed=seed)
        return self._obs(raw)

    def is_success(self) -> bool:
        return bool(self.ms.evaluate()["success"][0])

    def _step_sim(self, action: np.ndarray) -> dict[str, Any]:
        raw, _, _, _, _ = self.ms.step(torch.from_numpy(action)[None])
        return self._obs(raw)

    def close(self) -> None:
        ms = getattr(self, "ms", None)
        if ms is not None:
            ms.close()
            self.ms = None


KNOB_WIDTH = 0.024  # across the fingers


class SimplerExpert:
    """Scripted ``pd_ee_delta_pose`` expert with privileged poses: pick-and-lift, move-near, drawers.

    ManiSkill's motion planners plan joint-space paths (``pd_joint_pos``); the suite's action
    space is end-effector deltas, as SIMPLER's policies use, so the expert scripts waypoints in
    that space directly: above, down, close, lift, (carry, lower, open, retreat).

    Every phase ends on something the policy observes (the TCP within a tolerance of its
    waypoint, the fingers closed on the object or open again), never on a step count: a phase
    that held for N steps would label identical frames "hold" and "go on", which a policy that
    sees one frame cannot tell apart (a cloned policy then grasped and never lifted).
    """

    gain = 8.0  # action units per metre (an action of 1 moves the target 10 cm)
    max_change = 0.2  # per step and dimension of the arm's command (the gripper stays open/closed)
    open_width = 0.07  # finger opening (m) that counts as open again
    grip_margin = 0.004  # closed: the opening within this of the object's width
    patience = 60  # steps a phase may take before the expert gives up on it (the demo is then dropped)

    def reset(self, env: gym.Env) -> None:
        self.phase, self.count = None, 0
        self.arm: np.ndarray | None = None

    def _towards(self, env, target: np.ndarray, grip: float) -> tuple[np.ndarray, float]:
        err = target - env.tcp[:3]
        action = np.zeros(7)
        action[:3] = np.clip(self.gain * err, -1.0, 1.0)
        action[6] = grip
        return action, float(np.linalg.norm(err))

    def act(self, env: gym.Env, obs: dict[str, Any]) -> np.ndarray:
        genv = env.unwrapped
        ms: SimplerSceneEnv = genv.ms
        goal = tuple(ms.spec["goals"][0])
        self.count += 1
        plan = self._drawer_plan(ms, goal) if goal[0] == "drawer" else self._pick_plan(ms, goal)
        order = list(plan)
        if self.phase is None:
            self.phase = order[0]
        target, grip, until, value = plan[self.phase]
        action, dist = self._towards(genv, target, grip)
        width = float(np.sum(obs["state"][-2:]))  # the two finger joints: the gripper's opening
        done = (
            (until == "reach" and dist < value)
            or (until == "closed" and width <= value)
            or (until == "opened" and width >= value)
        )
        if done or self.count > self.patience:
            i = order.index(self.phase)
            if i + 1 < len(order):
                self.phase, self.count = order[i + 1], 0
        self.arm = rate_limited(self.arm, action[:6], self.max_change)
        action[:6] = self.arm
        return genv.action_map.to_policy(action)

    def _pick_plan(self, ms: SimplerSceneEnv, goal: tuple) -> dict[str, tuple]:
        a = goal[1]
        p = ms.obj_pos(a)
        if self.phase in (None, "above", "down"):
            self.grasp_xy = p[:2]
        gz = max(p[2], 0.015)
        plan = {
            "above": (np.array([*self.grasp_xy, gz + 0.1]), 1.0, "reach", 0.015),
            "down": (np.array([*self.grasp_xy, gz]), 1.0, "reach", 0.008),
            "close": (np.array([*self.grasp_xy, gz]), -1.0, "closed", ms.grasp_width[a] + self.grip_margin),
            "lift": (np.array([*self.grasp_xy, 0.16]), -1.0, "reach", 0.015),
        }
        if goal[0] == "near":
            if self.phase in (None, "above", "down", "close", "lift"):
                # Beside B along x: the fingers close along y, so neither finger passes between the cubes.
                b = ms.obj_pos(goal[2])
                side = np.sign(self.grasp_xy[0] - b[0]) or -1.0
                self.dest = b[:2] + np.array([0.05 * side, 0.0])  # fixed once carrying starts
            dest, h = self.dest, ms.half_height[a]
            plan.update(
                {
                    "carry": (np.array([*dest, 0.16]), -1.0, "reach", 0.015),
                    "lower": (np.array([*dest, h + 0.006]), -1.0, "reach", 0.008),
                    "open": (np.array([*dest, h + 0.006]), 1.0, "opened", self.open_width),
                    "retreat": (np.array([*dest, 0.16]), 1.0, "end", None),
                }
            )
        else:
            plan["hold"] = (np.array([*self.grasp_xy, 0.16]), -1.0, "end", None)
        return plan

    def _drawer_plan(self, ms: SimplerSceneEnv, goal: tuple) -> dict[str, tuple]:
        side, how = goal[1], goal[2]
        k = ms.knob_pos(side)
        if how == "open":  # pinch the knob from above, then pull (the target moves with the drawer)
            return {
                "above": (k + np.array([0.0, 0.0, 0.08]), 1.0, "reach", 0.012),
                "down": (k + np.array([0.0, 0.0, 0.0]), 1.0, "reach", 0.006),
                "close": (k, -1.0, "closed", KNOB_WIDTH + self.grip_margin),
                "pull": (k + np.array([-0.06, 0.0, 0.0]), -1.0, "end", None),
            }
        # Close: lower a closed hand in front of the knob, then push the knob home.
        return {
            "above": (k + np.array([-0.04, 0.0, 0.08]), -1.0, "reach", 0.012),
            "down": (k + np.array([-0.04, 0.0, 0.0]), -1.0, "reach", 0.008),
            "push": (k + np.array([0.2, 0.0, 0.0]), -1.0, "end", None),
        }
