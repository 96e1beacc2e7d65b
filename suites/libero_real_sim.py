"""The simulator side of the real LIBERO suites: LIBERO's own env behind the suite contract, and a
scripted pick-and-place expert over privileged object poses.

Imported only to make envs (LIBERO imports robosuite and torch and reads its BDDL files).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from suites import libero_compat, render_lod
from suites.rendering import fast_offscreen, make_current
from suites.tabletop import TabletopTaskEnv
from suites.variants import PERTURBATIONS, MujocoVariant, variant_rng


def _axis_angle(quat_xyzw: np.ndarray) -> np.ndarray:
    """The rotation vector of a unit quaternion, as LIBERO's policies read the end effector's pose."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(quat_xyzw).as_rotvec()


def _rotation(quat_xyzw: np.ndarray) -> np.ndarray:
    """The rotation matrix of a unit quaternion (robosuite's x, y, z, w order)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(quat_xyzw).as_matrix()


def _turn(target: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """The rotation vector (world frame, as OSC_POSE takes its rotation deltas) from the pose
    ``quat_xyzw`` to the orientation ``target`` (a rotation matrix)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(target @ _rotation(quat_xyzw).T).as_rotvec()


def _site_id(sim, name: str) -> int:
    """The MuJoCo id of site ``name``, -1 when the scene has none."""
    import mujoco

    return mujoco.mj_name2id(sim.model._model, mujoco.mjtObj.mjOBJ_SITE, name)


def _fixture_xml_poses(sim_env) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Each fixture's root body pose as the scene's MJCF has it (body id -> pos, quat wxyz)."""
    import xml.etree.ElementTree as ET

    from harness.api.errors import HarnessError

    root = ET.fromstring(sim_env.model.get_xml())
    poses = {}
    for fixture in sim_env.fixtures_dict.values():
        body = root.find(f".//body[@name='{fixture.root_body}']")
        other = {"euler", "axisangle", "xyaxes", "zaxis"} & set(body.attrib)
        if other:  # robosuite writes pos/quat; another orientation form would need MuJoCo's conversion
            raise HarnessError(f"fixture body {fixture.root_body!r} has orientation {sorted(other)}; expected pos/quat")
        pos = np.array(body.get("pos", "0 0 0").split(), float)
        quat = np.array(body.get("quat", "1 0 0 0").split(), float)
        poses[sim_env.sim.model.body_name2id(fixture.root_body)] = (pos, quat / np.linalg.norm(quat))
    return poses


class LiberoRealEnv(TabletopTaskEnv):
    """One LIBERO task: its scene and BDDL success predicate, reset to an official initial state
    (split ``eval``: index ``i`` of the task's 50) or to a fresh placement drawn by LIBERO's own
    region samplers from the episode seed (splits ``demo`` and ``val``: disjoint from the official
    states with probability one, from the same distribution).

    Observation: agent-view and wrist images rotated 180 degrees as LIBERO's datasets and policies
    use them (robosuite renders bottom row first), and LIBERO's 8-D proprio: end-effector position,
    its orientation as a rotation vector, the two finger positions.
    """

    def __init__(self, suite, task, image_size: int, variant: str | None = None) -> None:
        super().__init__(suite, task, image_size, variant)
        lib = libero_compat.load()
        folder, name = task.params["folder"], task.params["name"]
        self.official = libero_compat.init_states(folder, name)
        pictures = suite.cfg.pictures
        if not pictures:
            self.cameras = ()
            self.observation_space["images"] = gym.spaces.Dict({})
        self.env = lib["env" if pictures else "env_without_renderer"](
            bddl_file_name=str(libero_compat.bddl_file(folder, name)),
            camera_names=list(suite.cameras()),
            camera_heights=image_size,
            camera_widths=image_size,
            # A hard reset rebuilds the MuJoCo model, GL context and render twin (~10 s); an official
            # state is set on any model, and a fresh placement is drawn alike (_unplace_fixtures).
            hard_reset=False,
            **({} if pictures else {"use_camera_obs": False, "has_offscreen_renderer": False}),
        )
        if pictures:
            self._render_setup()
        self._fixture_poses = _fixture_xml_poses(self.sim_env)
        model = self.sim_env.sim.model
        self.perturb = (
            MujocoVariant(model._model, variant, cameras=[model.camera_name2id(c) for c in self.cameras])
            if variant in PERTURBATIONS
            else None
        )
        self.raw_obs: dict[str, Any] = {}

    @property
    def sim_env(self):
        """LIBERO's robosuite environment (object poses, BDDL predicates)."""
        return self.env.env

    def _render_setup(self) -> None:
        # LIBERO's scenes (~300k faces with the Panda) make llvmpipe vertex-bound: coarser visual
        # meshes for the pictures (suites.render_lod) and no multisampling (2.34 -> 3.16 rendered
        # steps per CPU-second at 64 px, two cameras, libero_spatial task 0).
        sim = self.sim_env.sim
        if self.suite.cfg.fast_render:
            fast_offscreen(sim, self.image_size, multisamples=0)
        if self.suite.cfg.visual_max_faces:  # after: the twin's context takes these settings
            render_lod.attach(sim, self.sim_env.model.get_xml(), self.suite.cfg.visual_max_faces)

    def _unplace_fixtures(self) -> None:
        # LIBERO places an object that starts on a fixture (a bowl on the stove, in a drawer) at the
        # fixture's site as the simulator reads it, and moves the fixture itself afterwards. On a
        # freshly compiled model (a hard reset, as LIBERO's own states were drawn) the fixture is at
        # its XML origin; after a soft reset it is where the last episode put it, and the object lands
        # off by that much (a bowl 0.9 m above the stove). With the XML poses back, a soft reset draws
        # exactly what a hard one does, without rebuilding the model (~5 s) and the render twin.
        model = self.sim_env.sim.model
        for body, (pos, quat) in self._fixture_poses.items():
            model.body_pos[body] = pos
            model.body_quat[body] = quat

    def _make_current(self) -> None:
        if self.cameras:  # no GL context without pictures
            make_current(self.sim_env.sim)

    def _obs(self, raw: dict[str, Any]) -> dict[str, Any]:
        self.raw_obs = raw
        images = {c: np.ascontiguousarray(raw[f"{c}_image"][::-1, ::-1]) for c in self.cameras}
        state = np.concatenate([raw["robot0_eef_pos"], _axis_angle(raw["robot0_eef_quat"]), raw["robot0_gripper_qpos"]])
        return {"images": images, "state": state.astype(np.float32)}

    def _reset_sim(self, seed: int, rng: np.random.Generator) -> dict[str, Any]:
        self._make_current()
        split = getattr(self, "_split", "eval")
        # LIBERO's region samplers draw from numpy's global generator: seed it for this episode
        # and put it back, so nothing else in the process sees the change.
        saved = np.random.get_state()
        np.random.seed(seed % 2**32)
        try:
            self.env.seed(seed)
            self._unplace_fixtures()
            if self.perturb is not None:  # model fields a soft reset keeps: drawn per episode, as the others
                self.perturb.apply(variant_rng(seed, self.variant))
            raw = self.env.reset()  # also clears robosuite's step counter (set_init_state does not)
            if split == "eval":
                raw = self.env.set_init_state(self.official[self._index % len(self.official)])
        finally:
            np.random.set_state(saved)
        for _ in range(self.suite.cfg.settle_steps):  # objects come to rest, as LIBERO's evaluations wait
            raw, _, _, _ = self.env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        return self._obs(raw)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = options or {}
        self._split = options.get("split", "eval")
        self._index = int(options.get("init_index", 0))
        if self._split == "eval" and self._index >= len(self.official):
            raise ValueError(f"init_index {self._index} out of range: LIBERO has {len(self.official)} states per task")
        return super().reset(seed=seed, options=options)

    def _step_sim(self, action: np.ndarray) -> dict[str, Any]:
        self._make_current()
        raw, _, _, _ = self.env.step(action)
        return self._obs(raw)

    def is_success(self) -> bool:
        return bool(self.env.check_success())

    def render(self) -> np.ndarray | None:
        return self._obs(self.raw_obs)["images"][self.cameras[0]] if self.raw_obs and self.cameras else None

    def close(self) -> None:
        env = getattr(self, "env", None)
        if env is not None:
            self._make_current()
            env.close()
            self.env = None


class LiberoPickPlaceExpert:
    """Scripted OSC_POSE pick-and-place for LIBERO's ``(On A B)`` / ``(In A B)`` goals: above A, down,
    close, lift, above B, down, open, up; a goal of several placements (LIBERO-10's "put both ...")
    is done one atom after the other, the next started once the current one holds and the hand is
    up again. A plate goes onto a region of the table by being pushed with the closed hand. A region
    of an object (the stove's cook region) is aimed at through its site. ``(TurnOn A)`` sweeps the bar
    of A's knob round its hinge with the closed hand. ``(Open R)`` of a drawer's region pulls its
    handle out with the hand turned to point at the cabinet (fingers opening up and down, so the hand
    stays clear of the handles above and below); a placement into a drawer that is shut opens it
    first; the hand turns back down before the next atom. Goals of other predicates (close, a hinged
    door, turn off) have no expert yet: a clear error.
    Positions come from the simulator (privileged); the
    gripper keeps LIBERO's initial downward orientation except while it works a drawer. A bowl is taken by its rim (its centre
    is empty), anything else at its centre. Commands are a clipped proportional law on the
    end-effector position error, ramped so they do not jump at phase switches."""

    gain = 12.0  # action per metre of error (OSC_POSE: an action of 1 moves up to 5 cm a step)
    hover = 0.12  # height above an object's base to travel at
    lift = 0.18
    max_retries = 2  # grasps tried again after a drop or a blocked descent
    narrow_opening = 0.022  # fingers' gap (m) for a descent tried again half open (fully open: ~0.08)

    placements = ("on", "in")  # the goal predicates the expert does
    turns = ("turnon",)  # a knob turned counter-clockwise (seen from above) by sweeping its grip
    knob_radius = 0.035  # where the closed hand sweeps, from the knob's axis (m): inside the bar's reach
    slides = ("open",)  # a drawer (a slide joint carries the region) pulled out by its handle
    handle_opening = 0.035  # fingers' gap (m) around a drawer's handle (wooden cabinet: a 1.6 cm bar)
    turn_gain = 3.0  # rotation action per radian of orientation error (OSC_POSE: 1 turns up to 0.5 rad a step)

    def __init__(self, task) -> None:
        self.task = task

    def reset(self, env: gym.Env) -> None:
        e: LiberoRealEnv = env.unwrapped
        self.atoms = goal_predicates(env)
        other = [a for a in self.atoms if a[0] not in (*self.placements, *self.turns, *self.slides)]
        if other:
            from harness.api.errors import HarnessError

            raise HarnessError(
                f"no expert for LIBERO task {self.task.id!r}: its goal {other[0]} is not a placement; "
                f"the expert does {' / '.join((*self.placements, *self.turns, *self.slides))} "
                "(pass data.tasks to run the tasks it covers)"
            )
        # Into a drawer that is shut ("open the top drawer and put the bowl inside" has the placement
        # as its only goal): open it first.
        self.atoms = [
            pre for atom in self.atoms for pre in ([["open", atom[2]], atom] if self._shut_drawer(e, atom) else [atom])
        ]
        self.prev = np.zeros(7)
        self.down = _rotation(e.raw_obs["robot0_eef_quat"])  # LIBERO's start: pointing down
        self._start(e, 0)

    def _start(self, e: LiberoRealEnv, stage: int) -> None:
        """Begin placing goal atom ``stage``."""
        self.stage = stage
        self.phase, self.t_phase = 0, 0
        self.slide = False
        if self.atoms[stage][0] in self.slides:
            self.predicate, self.obj = self.atoms[stage][:2]
            self._start_slide(e)
            return
        if self.atoms[stage][0] in self.turns:
            self.predicate, self.obj = self.atoms[stage][:2]
            self._start_turn(e)
            return
        self.predicate, self.obj, self.dest = self.atoms[stage]
        self.turn = False
        self.hold, self.retries, self.side, self.narrow = None, 0, 1.0, False
        # Carried high enough that the object's lowest point clears the destination's top and every
        # other object's (a tall bottle over a basket's rim and the cartons beside it), from the
        # bodies' extents as the episode starts; ``clear`` is that height above the destination.
        sim = e.sim_env.sim
        below = _extent(sim, self._body(e, self.obj))[1]
        others = [n for n in e.sim_env.objects_dict if n != self.obj] + [self.dest]
        tops = [self._top(e, n) for n in others]
        self.clear = max(tops) - self._pos(e, self.dest)[2] + below + 0.03
        # A plate goes onto a region of the table by being pushed (LIBERO's "push the plate to the
        # front of the stove"): flat and wide, it is no grasp for a rim-straddling hand.
        self.push = "plate" in self.obj and self._body(e, self.dest) < 0
        self.radius = _extent(sim, self._body(e, self.obj))[0]  # the plate's reach from its centre

    def _start_turn(self, e: LiberoRealEnv) -> None:
        # The knob: the body of the first hinge in the fixture's tree; its grip: the highest
        # colliding geom on it, kept as a direction in the knob's frame so it turns with it.
        import mujoco

        self.turn, self.push = True, False
        sim = e.sim_env.sim
        m, d = sim.model._model, sim.data._data
        root = self._body(e, self.obj)
        hinges = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        below = [j for j in hinges if self._under(m, int(m.jnt_bodyid[j]), root)]
        if not below:
            from harness.api.errors import HarnessError

            raise HarnessError(f"no knob to turn on {self.obj!r} (task {self.task.id!r}): it has no hinge")
        self.hinge, self.knob = below[0], int(m.jnt_bodyid[below[0]])
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == self.knob and m.geom_contype[g]]
        grip = max(geoms, key=lambda g: d.geom_xpos[g][2])  # the bar across the knob
        along = d.geom_xmat[grip].reshape(3, 3)[:, int(np.argmax(m.geom_size[grip]))]  # its long axis
        self.grip_local = d.xmat[self.knob].reshape(3, 3).T @ along
        # The fingertips (~1.2 cm below the hand's site) at the bar's middle height, above the knob's disk.
        self.sweep_z = float(d.geom_xpos[grip][2]) + 0.016

    @staticmethod
    def _drawer(e: LiberoRealEnv, region: str) -> tuple[int, dict] | None:
        """The slide joint that carries ``region`` (LIBERO's site object of the region names it) and
        its owner's articulation ranges; None when no slide joint carries it."""
        import mujoco

        s = e.sim_env
        m = s.sim.model._model
        site = s.object_sites_dict.get(region)
        if site is None:
            return None
        joints = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in site.joints]
        joints = [j for j in joints if j >= 0 and m.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE]
        ranges = getattr(s.get_object(site.parent_name), "object_properties", {}).get("articulation")
        return (joints[0], ranges) if joints and ranges else None

    def _shut_drawer(self, e: LiberoRealEnv, atom: list[str]) -> bool:
        """Whether ``atom`` puts something in a region of a drawer that LIBERO does not count open."""
        return atom[0] == "in" and self._drawer(e, atom[2]) is not None and not self._holds(e, ["open", atom[2]])

    def _start_slide(self, e: LiberoRealEnv) -> None:
        # The drawer's slide joint and LIBERO's range for the goal; ``out`` is the way it comes out,
        # its handle the colliding geom that stands out furthest that way, and ``q_goal`` a quarter
        # into the range (the drawer is pulled no further than it needs: fully out, it is in the way
        # of the hand going down beside it).
        from harness.api.errors import HarnessError

        self.slide, self.turn, self.push = True, False, False
        m, d = e.sim_env.sim.model._model, e.sim_env.sim.data._data
        drawer = self._drawer(e, self.obj)
        if drawer is None:
            raise HarnessError(
                f"no drawer to {self.predicate} at {self.obj!r} (task {self.task.id!r}): no slide joint carries "
                "that region; the expert opens drawers only (pass data.tasks to run the tasks it covers)"
            )
        self.joint, articulation = drawer
        ranges = articulation[_JOINT_GOALS[self.predicate]]
        lo, hi = m.jnt_range[self.joint]
        self.q_sign = 1.0 if abs(hi) > abs(lo) else -1.0  # dq per metre the drawer comes out
        self.out = d.xmat[m.jnt_bodyid[self.joint]].reshape(3, 3) @ m.jnt_axis[self.joint] * self.q_sign
        a, b = sorted(ranges)
        inside = b - a
        self.q_goal = (b - 0.25 * inside) if self.q_sign < 0 else (a + 0.25 * inside)  # nearer the way in
        body = int(m.jnt_bodyid[self.joint])
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body and m.geom_contype[g]]
        self.handle = max(geoms, key=lambda g: float(d.geom_xpos[g] @ self.out))
        # Pointing at the cabinet (the hand's z against ``out``), the fingers' axis (its y) vertical
        # to take the handle between them; the hand, ~20 cm long along that axis, then stays clear of
        # the handles above and below (from above, it cannot get past the one above).
        z, y = -self.out, np.array([0.0, 0.0, 1.0])
        self.point = np.stack([np.cross(y, z), y, z], axis=1)

    def _slide_act(self, e: LiberoRealEnv) -> np.ndarray:
        """Turn to point at the handle 10 cm out at its height, in around it, close on it, pull it out
        to ``q_goal``, let go, back off, and turn down again."""
        eef = np.array(e.raw_obs["robot0_eef_pos"])
        d = e.sim_env.sim.data._data
        bar = np.array(d.geom_xpos[self.handle])
        left = (self.q_goal - float(d.qpos[e.sim_env.sim.model._model.jnt_qposadr[self.joint]])) * self.q_sign
        rot, grip, limit, tol = self.point, 1.0, 1.0, 0.02
        if self.phase == 0:  # lined up closely: the fingers pass 5 mm above and below the handle
            target, tol = bar + self.out * 0.10, 0.006
        elif self.phase == 1:
            target, tol, limit = bar + self.out * 0.005, 0.006, 0.6
        elif self.phase == 2:  # the fingers close on it
            target = bar + self.out * 0.005
        elif self.phase == 3:  # out with it, the target a little ahead (a faster pull slips off the handle)
            target, limit = bar + self.out * np.clip(left + 0.02, 0.0, 0.06), 0.3
        elif self.phase == 4:  # let go
            target, grip = eef, -1.0
        else:  # back off, then turn down again
            if self.phase == 5 and self.t_phase == 0:
                self.back = eef + self.out * 0.08
            target, grip = self.back + (0, 0, 0.05 if self.phase == 6 else 0), -1.0
            rot = self.point if self.phase == 5 else self.down
        if self.phase <= 1:
            # Fingers a little wider than the handle is thick: wide open, the lower one catches what
            # stands in front of the drawer below it (a bowl on the table).
            grip = self._grip_towards(e, self.handle_opening)
        err = target - eef
        turn = _turn(rot, e.raw_obs["robot0_eef_quat"])
        turned = float(np.linalg.norm(turn))
        if self.phase == 3:
            done = self._holds(e, self.atoms[self.stage]) and abs(left) < 0.01 or self.t_phase >= 150
        elif self.phase in (2, 4):
            done = self.t_phase >= (10 if self.phase == 2 else 6)
        elif self.phase == 6:  # turned down is what matters (the arm may not reach the spot at that pose)
            done = turned < 0.1 or self.t_phase >= 40
        else:
            done = (np.linalg.norm(err) < tol and turned < 0.08) or self.t_phase >= 80
        if done and self.phase == 6 and self.stage + 1 < len(self.atoms):
            self._start(e, self.stage + 1)
            return self._act(e)
        if done and self.phase < 6:
            self.phase, self.t_phase = self.phase + 1, 0
        else:
            self.t_phase += 1
        return self._command(err, grip, limit, self.turn_gain * turn)

    @staticmethod
    def _under(m, body: int, root: int) -> bool:
        while body not in (0, root):
            body = int(m.body_parentid[body])
        return body == root

    def _turn_act(self, e: LiberoRealEnv) -> np.ndarray:
        """Closed hand down beyond the bar's end (45 degrees clockwise of it), then swept counter-clockwise
        round the knob's axis, the target always 0.4 rad ahead of the hand, so it pushes the grip
        round; up once LIBERO's check holds."""
        d = e.sim_env.sim.data._data
        eef = np.array(e.raw_obs["robot0_eef_pos"])
        centre = d.xanchor[self.hinge]  # the knob's axis
        grip = d.xmat[self.knob].reshape(3, 3) @ self.grip_local
        grip_angle = np.arctan2(grip[1], grip[0])
        hand = eef[:2] - centre[:2]
        hand_angle = np.arctan2(hand[1], hand[0])
        r = self.knob_radius
        if self.phase <= 1:
            # Down clear of the bar (the fingers reach ~3 cm sideways): beyond its end, 45 degrees behind
            start = grip_angle - np.pi / 4
            xy = centre[:2] + 0.06 * np.array([np.cos(start), np.sin(start)])
            target, tol = np.r_[xy, self.sweep_z + (self.hover if self.phase == 0 else 0.0)], 0.01
        elif self.phase == 2:
            ahead = hand_angle + 0.4
            target, tol = np.r_[centre[:2] + r * np.array([np.cos(ahead), np.sin(ahead)]), self.sweep_z], None
        else:
            target, tol = np.r_[eef[:2], self.sweep_z + self.hover], None
        err = target - eef
        if self.phase == 2:
            done = self._holds(e, self.atoms[self.stage]) or self.t_phase >= 200
        else:
            done = tol is not None and np.linalg.norm(err) < tol or (self.phase < 2 and self.t_phase >= 60)
        if self.phase == 3 and self.t_phase >= 12 and self.stage + 1 < len(self.atoms):
            self._start(e, self.stage + 1)
        elif done and self.phase < 3:
            self.phase, self.t_phase = self.phase + 1, 0
        else:
            self.t_phase += 1
        return self._command(err, 1.0, 0.5 if self.phase == 2 else 1.0)

    def _command(self, err: np.ndarray, grip: float, limit: float = 1.0, turn: np.ndarray | None = None) -> np.ndarray:
        """The clipped proportional move towards the target, ramped from the last command, and the grip;
        ``turn``: a rotation command (zero: the orientation is held)."""
        cmd = np.zeros(7)
        cmd[:3] = np.clip(self.gain * err, -limit, limit)
        if turn is not None:
            cmd[3:6] = np.clip(turn, -1.0, 1.0)
        cmd[6] = grip
        cmd[:6] = self.prev[:6] + np.clip(cmd[:6] - self.prev[:6], -0.3, 0.3)  # ramped
        self.prev = cmd
        return cmd.astype(np.float32)

    @staticmethod
    def _grip_towards(e: LiberoRealEnv, opening: float) -> float:
        # The Panda's gripper integrates the command's sign (-1 opens, +1 closes, 0 holds): steer the
        # fingers' gap (metres) to ``opening``.
        fingers = e.raw_obs["robot0_gripper_qpos"]
        gap = float(fingers[0] - fingers[1])
        return 0.0 if abs(gap - opening) < 0.004 else (1.0 if gap > opening else -1.0)

    @staticmethod
    def _holds(e: LiberoRealEnv, atom: list[str]) -> bool:
        # LIBERO's own check of one goal atom (its success is all of them together)
        return bool(e.sim_env._eval_predicate(list(atom)))

    def _body(self, e: LiberoRealEnv, name: str) -> int:
        sim = e.sim_env
        if name in sim.objects_dict:
            body = sim.objects_dict[name].root_body
        elif name in sim.fixtures_dict:
            body = sim.fixtures_dict[name].root_body
        else:  # a region of an object ("basket_1_contain_region"): the object it belongs to
            owner = next((n for n in [*sim.objects_dict, *sim.fixtures_dict] if name.startswith(n)), None)
            return self._body(e, owner) if owner is not None else -1  # -1: a region of the table
        return sim.sim.model.body_name2id(body)

    def _pos(self, e: LiberoRealEnv, name: str) -> np.ndarray:
        sim = e.sim_env.sim
        body = self._body(e, name)
        if body < 0:  # a region of the table ("main_table_stove_front_region"): its site
            return np.array(sim.data.get_site_xpos(name))
        pos = np.array(sim.data.body_xpos[body])
        if _site_id(sim, name) >= 0:
            # A region of an object: its site's place at the object's height (the stove's cook
            # region lies 15 cm from the stove's origin; a basket's is at its centre).
            pos[:2] = sim.data.site_xpos[_site_id(sim, name)][:2]
        return pos

    def _top(self, e: LiberoRealEnv, name: str) -> float:
        """Height of the highest point of ``name`` (a table region: its site's height)."""
        body = self._body(e, name)
        if body < 0:
            return float(e.sim_env.sim.data.get_site_xpos(name)[2])
        return float(e.sim_env.sim.data.body_xpos[body][2]) + _extent(e.sim_env.sim, body)[2]

    def _grasp_offset(self) -> np.ndarray:
        # The akita bowl's collision wall stands at a radius of ~4.7 cm (its XML, scale 0.7): the
        # fingers straddle it there, closing along y as the Panda's start pose holds them.
        # ``side`` picks the rim's near or far side (the other one is tried when the hand cannot get down).
        return np.array([0.0, 0.047 * self.side, 0.0]) if "bowl" in self.obj else np.zeros(3)

    def _push_target(self, e: LiberoRealEnv, eef: np.ndarray) -> tuple[np.ndarray, float | None]:
        """Closed hand behind the plate's near rim, down to just above the table, then on along the
        line from the plate to the region (recomputed each step, so a plate that turns aside is
        pushed back onto it), then up. Returns the hand's target and the arrival tolerance."""
        obj, dest = self._pos(e, self.obj), self._pos(e, self.dest)
        u = dest[:2] - obj[:2]
        u = u / (np.linalg.norm(u) + 1e-9)
        behind = obj[:2] - u * (self.radius + 0.03)
        low = obj[2] + 0.005  # the fingertips at the rim's height, just above the table
        targets = [
            (np.r_[behind, obj[2] + self.hover], 0.015),
            (np.r_[behind, low], 0.01),
            (np.r_[obj[:2] + u * 0.06, low], None),  # aimed past the centre: a steady push, not a touch
            (np.r_[eef[:2], obj[2] + self.lift], None),
        ]
        return targets[min(self.phase, len(targets) - 1)]

    def _push_act(self, e: LiberoRealEnv) -> np.ndarray:
        eef = np.array(e.raw_obs["robot0_eef_pos"])
        target, tol = self._push_target(e, eef)
        err = target - eef
        if self.phase == 2:
            done = self._holds(e, self.atoms[self.stage]) or self.t_phase >= 200
        else:
            done = (np.linalg.norm(err) < tol) if tol is not None else False
        done = done or (self.phase < 2 and self.t_phase >= 60)
        self.phase, self.t_phase = (self.phase + 1, 0) if done and self.phase < 3 else (self.phase, self.t_phase + 1)
        # closed: a flat fist pushes, open fingers would catch the rim; slower while pushing
        return self._command(err, 1.0, 0.5 if self.phase == 2 else 1.0)

    def act(self, env: gym.Env, obs: dict[str, Any]) -> np.ndarray:
        return self._act(env.unwrapped)

    def _act(self, e: LiberoRealEnv) -> np.ndarray:
        if self.slide:
            return self._slide_act(e)
        if self.turn:
            return self._turn_act(e)
        if self.push:
            return self._push_act(e)
        up_again = self.phase == 7 and self.t_phase >= 12
        if up_again and self.stage + 1 < len(self.atoms) and self._holds(e, self.atoms[self.stage]):
            self._start(e, self.stage + 1)
            if self.slide or self.turn:
                return self._act(e)
        eef = np.array(e.raw_obs["robot0_eef_pos"])
        obj = self._pos(e, self.obj)
        dest = self._pos(e, self.dest)
        grasp = obj + self._grasp_offset()
        if self.phase <= 2:  # where the grasp is made, kept for the lift
            self.grasp_at = np.r_[grasp[:2], obj[2] + (0.035 if "bowl" in self.obj else 0.01)]
            self.lift_z = max(obj[2] + self.lift, dest[2] + self.clear + (grasp[2] - obj[2]) + 0.035)
        if self.phase == 3 and self.t_phase == 0:
            self.hold = eef - obj  # where the object sits in the hand, as grasped
        dropped = 3 <= self.phase <= 5 and np.linalg.norm(eef - obj - self.hold) > 0.06
        if dropped and self.retries < self.max_retries:
            # It no longer moves with the hand: start again from above it.
            self.phase, self.t_phase, self.retries = 0, 0, self.retries + 1
        # Once held, the object is steered, not the hand: the eef goes where it puts the object
        # over its destination (a bowl held by its rim swings off the hand's axis as it is carried);
        # a dropped object is not steered (the target would run away with the hand).
        held = eef - obj if self.phase >= 3 and not dropped else (self.hold if self.phase >= 3 else np.zeros(3))
        over_dest = dest + np.r_[held[:2], 0.0]
        release_z = dest[2] + (0.06 if self.predicate == "in" else 0.03) + held[2]
        # (target position, gripper, arrival tolerance or None for a fixed duration)
        phases = [
            (np.r_[grasp[:2], obj[2] + self.hover], -1.0, 0.015),
            (self.grasp_at, -1.0, 0.01),
            (self.grasp_at, 1.0, None),
            (np.r_[self.grasp_at[:2], self.lift_z], 1.0, 0.02),
            (np.r_[over_dest[:2], dest[2] + max(self.lift, self.clear) + held[2]], 1.0, 0.015),
            (np.r_[over_dest[:2], release_z], 1.0, 0.01),
            (eef, -1.0, None),
            (np.r_[eef[:2], dest[2] + self.lift], -1.0, None),
        ]
        p = min(self.phase, len(phases) - 1)
        target, grip, tol = phases[p]
        err = target - eef
        arrived = np.linalg.norm(err) < tol if tol is not None else self.t_phase >= 12
        # Blocked on the way down: no progress over 10 steps while still 2 cm or more above the grasp.
        if self.t_phase % 10 == 0:
            self.z_check, stalled = eef[2], self.t_phase > 0 and self.z_check - eef[2] < 0.002
        else:
            stalled = False
        blocked = self.phase == 1 and stalled and err[2] < -0.02 and not arrived
        if blocked and "bowl" in self.obj and self.retries < self.max_retries:
            # Blocked on the way down: an open finger on a drawer's wall (a bowl in the drawer) is
            # tried again with the hand half open; then the rim's other side (a cabinet's top).
            if not self.narrow:
                self.narrow = True
            else:
                self.side = -self.side
            self.phase, self.t_phase, self.retries = 0, 0, self.retries + 1
        elif (arrived or self.t_phase >= 60) and self.phase < len(phases) - 1:
            self.phase, self.t_phase = self.phase + 1, 0
        else:
            self.t_phase += 1
        if self.narrow and self.phase <= 1:
            grip = self._grip_towards(e, self.narrow_opening)
        return self._command(err, grip)


_JOINT_GOALS = {
    "open": "default_open_ranges",
    "close": "default_close_ranges",
    "turnon": "default_turnon_ranges",
    "turnoff": "default_turnoff_ranges",
}


def goal_predicates(env: gym.Env) -> list[list[str]]:
    """The task's BDDL goal as a list of atoms ``[predicate, arg, ...]`` (predicate lower-case)."""
    atoms = env.unwrapped.sim_env.parsed_problem["goal_state"]
    return [[a[0].lower(), *a[1:]] for a in atoms]


def _extent(sim, body_id: int) -> tuple[float, float, float]:
    """How far an object's geoms reach from its body origin along y, below it and above it
    (metres), from the corners of each geom's bounding box in the world frame."""
    m, d = sim.model._model, sim.data._data
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    side, below, top = 0.0, 0.0, 0.0
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        while b not in (0, body_id):
            b = int(m.body_parentid[b])
        if b == body_id:
            local = m.geom_aabb[g][:3] + signs * m.geom_aabb[g][3:]
            corners = d.geom_xpos[g] + local @ d.geom_xmat[g].reshape(3, 3).T - d.xpos[body_id]
            side = max(side, float(np.abs(corners[:, 1]).max()))
            below = max(below, float(-corners[:, 2].min()))
            top = max(top, float(corners[:, 2].max()))
    return side, below, top


def teleport_to_goal(env: gym.Env, drop: float, settle_steps: int = 25, turn: str = "") -> bool:
    """Put the scene into a state that should meet the task's goal, by hand, and say whether
    LIBERO's success check agrees. ``On`` / ``In`` goals first: the object goes ``drop`` metres
    above its target (a body's origin or a region's site; several objects bound for one target side
    by side) with the target's articulation open if it has one (a drawer), and falls while the arm
    holds still; ``turn`` first sets its orientation: "x" / "y" turn it 90 degrees about that world
    axis from where it is, "zx" / "zy" stand it on end from the world frame, turned 90 degrees
    about z (a bowl into a drawer, a bottle onto a rack, a book into a slot). ``settle_steps=0``
    checks the placement without physics (a region's check needs no contact). Then the articulated goals (open, close, turn on/off) set their joints to the
    middle of LIBERO's own range for that state, carrying what lies in a moving region along.

    A check that the success predicates are wired (tests), not an expert: the arm could not
    reach most of these states this way.
    """
    e: LiberoRealEnv = env.unwrapped
    s = e.sim_env
    sim = s.sim

    def set_joints(name: str, key: str) -> bool:
        site = s.object_sites_dict.get(name)
        owner = s.get_object(site.parent_name) if site is not None else s.get_object(name)
        ranges = getattr(owner, "object_properties", {}).get("articulation", {}).get(key)
        if ranges is None:
            return False
        for joint in site.joints if site is not None else owner.joints:
            sim.data.qpos[sim.model.get_joint_qpos_addr(joint)] = float(np.mean(ranges))
        return True

    def target_pos(target: str) -> np.ndarray:
        if target in s.object_sites_dict:
            return np.array(sim.data.get_site_xpos(target))
        return np.array(sim.data.body_xpos[s.obj_body_id[target]])

    def put(obj: str, where: np.ndarray, turn: np.ndarray | None = None) -> None:
        joint = s.objects_dict[obj].joints[-1]  # a movable object's free joint
        addr = sim.model.get_joint_qpos_addr(joint)[0]
        sim.data.qpos[addr : addr + 3] = where
        if turn is not None:  # MuJoCo quaternions are wxyz
            sim.data.qpos[addr + 3 : addr + 7] = np.roll(turn, 1)
        vaddr = sim.model.get_joint_qvel_addr(joint)[0]
        sim.data.qvel[vaddr : vaddr + 6] = 0.0

    # The arm is held where it is by restoring its joints after every physics step: stepping the
    # env instead would render both cameras each control step (most of the check's time).
    names = [sim.model.joint_id2name(j) or "" for j in range(sim.model.njnt)]
    held = [j for j, n in enumerate(names) if n.startswith(("robot0_", "gripper0_"))]
    qpos_at = np.array([sim.model.jnt_qposadr[j] for j in held], int)
    qvel_at = np.array([sim.model.jnt_dofadr[j] for j in held], int)
    substeps = int(round(s.control_timestep / s.model_timestep))

    def settle() -> None:
        sim.forward()
        hold = sim.data.qpos[qpos_at].copy()
        for _ in range(settle_steps * substeps):
            sim.step()
            sim.data.qpos[qpos_at], sim.data.qvel[qvel_at] = hold, 0.0
        sim.forward()

    atoms = goal_predicates(env)
    placements = [(obj, target) for pred, *args in atoms if pred in ("on", "in") for obj, target in [args]]
    for target in {t for _, t in placements}:
        set_joints(target, "default_open_ranges")  # a drawer or door takes things in when open
    sim.forward()
    offsets: dict[str, np.ndarray] = {}
    for target in dict.fromkeys(t for _, t in placements):
        bound = [o for o, t in placements if t == target]
        quat = None
        for obj in bound:
            body = s.obj_body_id[obj]
            if turn:
                from scipy.spatial.transform import Rotation

                rot = Rotation.from_euler(turn, [90] * len(turn), degrees=True)
                if len(turn) == 1:
                    rot = rot * Rotation.from_quat(np.roll(sim.data.xquat[body], -1))
                quat = rot.as_quat()
                put(obj, sim.data.body_xpos[body], quat)
        sim.forward()
        reach = max(_extent(sim, s.obj_body_id[o])[0] for o in bound) + 0.003
        for k, obj in enumerate(bound):  # side by side along y, centred on the target
            side = (k - (len(bound) - 1) / 2) * 2 * reach
            below = _extent(sim, s.obj_body_id[obj])[1] if settle_steps else 0.0
            put(obj, target_pos(target) + np.array([0.0, side, below + drop]), quat)
    settle()
    for obj, target in placements:
        offsets[obj] = np.array(sim.data.body_xpos[s.obj_body_id[obj]]) - target_pos(target)
    for pred, *args in atoms:
        if pred in _JOINT_GOALS:
            set_joints(args[0], _JOINT_GOALS[pred])
    sim.forward()
    for obj, target in placements:  # what lies in a drawer moves with it
        put(obj, target_pos(target) + offsets[obj] + np.array([0.0, 0.0, 0.002]))
    settle()
    return e.is_success()
