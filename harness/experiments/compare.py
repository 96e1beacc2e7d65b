"""``harness compare A B``: two trained policies evaluated in rounds on the same initial states until
the sequential test (harness/evaluation/sequential.py) decides or the cap is reached.

A round is one initial state of every task, A's episode then B's. Every pair is logged to MLflow as
it is fed to the test (``pair/a``, ``pair/b`` at the pair's index, in the experiment
``harness-compare``), so an interrupted comparison resumes from the pairs already logged: the test
is replayed on them (its randomisation is seeded) and the evaluation goes on from the next round.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass

from harness import faults
from harness.api.errors import UsageError
from harness.api.paths import data_dir
from harness.config import cell_tasks
from harness.evaluation.closed_loop import evaluate
from harness.evaluation.sequential import PairedSequentialTest, fixed_n
from harness.experiments.build import make_suite
from harness.experiments.policy import TrainedPolicy, load_policy
from harness.tracking.store import Tracker

EXPERIMENT = "harness-compare"


@dataclass
class Comparison:
    """What a comparison decided and what it cost."""

    decision: str
    pairs: int  # pairs the test used
    episodes: int  # episodes run (both policies; a round may end past the decision)
    successes_a: int
    successes_b: int
    cap: int
    fixed_n: int  # pairs per policy a fixed-N test needs for 80% power at the observed rates
    run_id: str
    resumed_pairs: int = 0


def _episodes(p: TrainedPolicy, suite, tasks, index: int, split: str) -> dict[str, bool]:
    e = p.cfg.eval
    records = evaluate(
        p.backbone,
        suite,
        tasks,
        p.spec,
        episodes_per_task=1,
        parallel_envs=min(e.parallel_envs, len(tasks)),
        workers=e.workers,
        image_size=p.cfg.data.image_size,
        max_episode_steps=e.max_episode_steps,
        split=split,
        first_index=index,
    )
    return {r.task: r.success for r in records}


def compare(
    a: str,
    b: str,
    suite_name: str,
    *,
    alpha: float = 0.05,
    cap: int | None = None,
    split: str = "eval",
    log: Callable[[str], None] = print,
) -> Comparison:
    """Evaluate runs (or policy folders) ``a`` and ``b`` pair by pair on ``suite_name`` until decided."""
    pa, pb = load_policy(a), load_policy(b)
    for name, p in (("A", pa), ("B", pb)):
        if p.cfg.suite != suite_name:
            raise UsageError(f"{name} ({p.source}) was trained on suite {p.cfg.suite}, not {suite_name}")
    if pa.cfg.suite_cfg != pb.cfg.suite_cfg:
        raise UsageError(f"A and B use different settings of suite {suite_name}: their initial states would differ")
    suite = make_suite(pa.cfg)
    _, tasks = cell_tasks(pa.cfg, suite)
    cap = cap or pa.cfg.eval.episodes_per_task * len(tasks)
    if cap < 1:
        raise UsageError(f"--cap {cap} must be >= 1")
    test = PairedSequentialTest(alpha, cap)
    key_blob = json.dumps([pa.source, pb.source, suite_name, alpha, cap, split], sort_keys=True)
    key = hashlib.sha256(key_blob.encode()).hexdigest()[:16]
    tracker = Tracker(data_dir(), experiment=EXPERIMENT)
    resume_id = tracker.find_unfinished(key)
    tags = {
        "config_hash": key,
        "a": pa.source,
        "b": pb.source,
        "a.method": pa.cfg.method,
        "b.method": pb.cfg.method,
        "suite": suite_name,
    }
    run_id = tracker.start(tags, f"compare-{pa.cfg.method}-vs-{pb.cfg.method}-{suite_name}", resume_id)
    log(f"mlflow run {run_id} ({'resumed' if resume_id else 'new'}) in {tracker.uri}, experiment {EXPERIMENT}")
    episodes = 0
    with tracker.ending():
        if resume_id is None:
            tracker.log_params({"alpha": alpha, "cap": cap, "split": split, "tasks": ",".join(t.id for t in tasks)})
        done = _logged_pairs(tracker, run_id)
        for x, y in done:
            test.update(x, y)
        if done:
            log(f"resume: {len(done)} pairs already logged; the test is at: {test.decision}")
        step, index = len(done), len(done) // len(tasks)
        t0 = time.time()
        while not test.done:
            ra = _episodes(pa, suite, tasks, index, split)
            rb = _episodes(pb, suite, tasks, index, split)
            episodes += 2 * len(tasks)
            for task in tasks:
                if test.done:
                    break
                if index * len(tasks) + tasks.index(task) < step:
                    continue  # logged before an interruption: already fed to the test
                step += 1
                test.update(ra[task.id], rb[task.id])
                tracker.log_metrics({"pair/a": float(ra[task.id]), "pair/b": float(rb[task.id])}, step=step)
            tracker.flush()
            index += 1
            log(
                f"round {index}: {test.pairs} pairs, A {test.successes_a}/{test.pairs}, "
                f"B {test.successes_b}/{test.pairs}: {test.decision}"
            )
            if not test.done:
                faults.interrupt_at("round", index)  # tests only (HARNESS_INTERRUPT_AFTER_ROUND)
        v = test.verdict()
        n_fixed = fixed_n(v.successes_a / v.pairs, v.successes_b / v.pairs, alpha, 0.8)
        result = Comparison(
            v.decision, v.pairs, episodes, v.successes_a, v.successes_b, cap, n_fixed, run_id, len(done)
        )
        tracker.log_metrics(
            {
                "pairs_used": v.pairs,
                "episodes_run": episodes,
                "success_a": v.successes_a / v.pairs,
                "success_b": v.successes_b / v.pairs,
                "fixed_n_pairs": min(n_fixed, 10**6),
                "eval_time_s": time.time() - t0,
            },
            step=v.pairs,
        )
        tracker.set_tags({"decision": v.decision})
    return result


def _logged_pairs(tracker: Tracker, run_id: str) -> list[tuple[bool, bool]]:
    a = {m.step: m.value for m in tracker.client.get_metric_history(run_id, "pair/a")}
    b = {m.step: m.value for m in tracker.client.get_metric_history(run_id, "pair/b")}
    steps = sorted(set(a) & set(b))
    pairs = []
    for expected, s in enumerate(steps, start=1):
        if s != expected:
            break  # a gap: keep the unbroken prefix
        pairs.append((bool(a[s]), bool(b[s])))
    return pairs
