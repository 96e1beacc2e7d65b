"""CALVIN-style long-horizon suite on robosuite: language-instructed chains of five sub-tasks.

CALVIN (Mees et al., 2022) evaluates a policy on chains of five instructions: the next instruction
is given only once the current sub-task has succeeded, the chain stops at the first sub-task that
fails (runs out of its steps), and the score is the average number of sub-tasks completed (0-5),
with the success rate of the first 1..5. Its scenes and assets are a download, so this suite
rebuilds the protocol in the harness's own robosuite scene: three cubes and two plates, and a pool
of sub-tasks the scripted expert can do (put a cube on a plate, stack a cube on another).

- Target tasks are fixed chains of five sub-tasks, each feasible from the state the previous
  ones leave (a cube under another cannot be moved; a plate or cube holds one cube), drawn once
  with a fixed seed; every chain's initial states jitter the same layout.
- Source tasks (pretraining) are the single sub-tasks from the initial layout.
- Demonstrations are the expert's chains cut into one trajectory per sub-task, each with that
  sub-task's instruction (CALVIN's language-annotated windows).
"""

from __future__ import annotations

import itertools

import numpy as np

from harness.api.registry import SUITES
from harness.api.specs import Task
from suites.libero import _LiberoSuite, _obj

CUBES = ("red", "green", "blue")
PLATES = ("yellow", "pink")
CHAIN_LENGTH = 5
SUBTASK_STEPS = (
    200  # steps a sub-task may take (the funnel expert needs 90-130, its retreat from the last one included)
)


def _scene() -> list[dict]:
    cubes = [_obj(f"{c}_cube", "cube", xy, c) for c, xy in zip(CUBES, ((-0.08, -0.15), (-0.08, 0.0), (-0.08, 0.15)))]
    plates = [_obj(f"{p}_plate", "plate", xy, p) for p, xy in zip(PLATES, ((0.12, -0.12), (0.12, 0.12)))]
    return cubes + plates


def subtask_pool() -> list[dict]:
    """Every sub-task: put a cube on a plate, stack a cube on another (instruction and goal)."""
    pool = [
        {"instruction": f"put the {c} cube on the {p} plate", "goal": ("on", f"{c}_cube", f"{p}_plate")}
        for c in CUBES
        for p in PLATES
    ]
    pool += [
        {"instruction": f"stack the {a} cube on the {b} cube", "goal": ("on", f"{a}_cube", f"{b}_cube")}
        for a, b in itertools.permutations(CUBES, 2)
    ]
    return pool


def feasible(support: dict[str, str], goal: tuple) -> bool:
    """Whether ``goal`` ("on", a, b) can be done next when each cube stands on ``support[cube]``:
    a and b are clear (nothing on them; a plate takes one cube) and a is not on b already."""
    _, a, b = goal
    clear = lambda x: x not in support.values()  # noqa: E731
    return a != b and support[a] != b and clear(a) and clear(b)


def sample_chains(n: int, seed: int = 0) -> list[list[dict]]:
    """``n`` distinct chains of CHAIN_LENGTH feasible sub-tasks from the initial layout."""
    rng = np.random.default_rng(seed)
    pool = subtask_pool()
    chains: list[list[dict]] = []
    while len(chains) < n:
        support = {f"{c}_cube": "table" for c in CUBES}
        chain = []
        for _ in range(CHAIN_LENGTH):
            options = [s for s in pool if feasible(support, s["goal"])]
            pick = options[rng.integers(len(options))]
            chain.append(pick)
            support[pick["goal"][1]] = pick["goal"][2]
        if all(chain != c for c in chains):
            chains.append(chain)
    return chains


@SUITES.register("calvin-style")
class CalvinStyle(_LiberoSuite):
    """CALVIN-style: chains of five instructed sub-tasks (place, stack); scored by sub-tasks completed."""

    default_max_steps = CHAIN_LENGTH * SUBTASK_STEPS
    chain_length = CHAIN_LENGTH  # the harness reports the average number of sub-tasks completed
    primary_metric = "avg_len"
    n_chains = 6
    # libero-spatial's recipe (the same robot, objects and expert); 10 chains per task are 50
    # sub-task demonstrations each.
    defaults = {
        "train.steps": 6000,
        "train.schedule": "cosine",
        "data.demos_per_task": 10,
        "suite.expert": "funnel",
        "suite.object_yaw": 0.0,
        # Pictures 2.3x cheaper (54 -> 23 ms per rendered step at 64 px, both cameras): a chain's
        # demonstration is ~600 steps, so demos and evaluation are mostly rendering.
        "suite.visual_max_faces": 1000,
        "suite.antialias": False,
    }

    def _chain_task(self, k: int, chain: list[dict]) -> Task:
        instruction = "; then ".join(s["instruction"] for s in chain)
        return Task(
            f"chain-{k}",
            instruction,
            self.max_steps,
            {"scene": _scene(), "chain": chain, "subtask_steps": SUBTASK_STEPS},
            subtasks=tuple(s["instruction"] for s in chain),
        )

    def tasks(self) -> list[Task]:
        return [self._chain_task(k, c) for k, c in enumerate(sample_chains(self.n_chains))]

    def source_tasks(self) -> list[Task]:
        return [
            Task(
                "single-" + s["instruction"].replace(" the ", " ").replace(" ", "-"),
                s["instruction"],
                SUBTASK_STEPS,
                {"scene": _scene(), "goals": [s["goal"]]},
            )
            for s in subtask_pool()
        ]

    def all_instructions(self) -> tuple[str, ...]:
        subs = [s["instruction"] for s in subtask_pool()]
        return tuple(dict.fromkeys([*(t.instruction for t in self.tasks()), *subs]))

    def segments(self, task: Task, traj: dict) -> list[tuple[str, dict]]:
        """A chain's demonstration cut at each sub-task's success: (instruction, trajectory) per sub-task."""
        if "chain" not in task.params:
            return [(task.instruction, traj)]
        done = traj["completed"]  # sub-tasks completed before each step
        out = []
        for k, sub in enumerate(task.params["chain"]):
            idx = np.flatnonzero(done == k)
            if len(idx):
                out.append(
                    (
                        sub["instruction"],
                        {
                            key: ({c: v[idx] for c, v in val.items()} if key == "images" else val[idx])
                            for key, val in traj.items()
                        },
                    )
                )
        return out
