"""One cell of the comparison matrix: demos -> split -> adapt -> closed-loop eval -> MLflow.

This is the only module that knows suites, backbones and methods at once.
"""

from __future__ import annotations

import csv
import io
import json
import resource
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from harness.api.method import Method
from harness.api.paths import data_dir, sub
from harness.config import RunConfig, cell_tasks
from harness.data import demos
from harness.data.protocol import BatchSampler, HiddenActions, LabeledDataset, UnlabeledDataset, split
from harness.device import model_device, resolve_device, resolve_precision, to_device
from harness.evaluation.closed_loop import EpisodeRecord, evaluate
from harness.evaluation.stats import wilson
from harness.experiments.build import apply_peft, make_method, make_policy, make_suite, policy_spec
from harness.tracking.provenance import git_commit, machine, package_versions
from harness.tracking.store import Tracker
from harness.training.diagnostics import codebook_collapsed, latent_metrics
from harness.training.loop import train


@dataclass
class CellResult:
    """What a finished cell returns (also printed and logged)."""

    run_id: str
    records: list[EpisodeRecord]
    metrics: dict[str, float]
    config_hash: str
    collapsed: bool | None = None  # a latent action model's codebook stayed at one code after warm-up

    @property
    def success_mean(self) -> float:
        return self.metrics["success_mean"]


def cpu_seconds() -> float:
    """User and system CPU seconds of this process and of its finished child processes."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def set_determinism(seed: int, threads: int) -> None:
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)


def run_cell(cfg: RunConfig, *, resume: bool = False, log: Callable[[str], None] = print) -> CellResult:
    """Run the cell end to end; the MLflow run ends FINISHED only when everything succeeded."""
    started = time.time()
    cpu_started = cpu_seconds()
    home = data_dir()
    changed = cfg.overrides()
    log(
        f"cell {cfg.config_hash()}: {cfg.method} / {cfg.backbone} / {cfg.suite} ({cfg.label_regime}, seed {cfg.seed}, "
        f"profile {cfg.profile}{', ' + changed if changed else ''}); data directory: {home}"
    )
    tracker = Tracker(home)  # a store that cannot be opened stops the cell before any expensive work
    set_determinism(cfg.seed, cfg.train.threads)

    suite = make_suite(cfg)
    variant = cfg.eval.variant
    tasks, eval_tasks = cell_tasks(cfg, suite)
    trajs, expert_rates, demo_path = demos.build_or_load(
        suite, tasks, cfg.data.demos_per_task, cfg.data.image_size, sub("demos"), log=log, workers=cfg.data.workers
    )
    if eval_tasks != tasks:  # variant unseen-task: train without the held-out tasks, evaluate on them alone
        held = {t.id for t in eval_tasks}
        trajs = [tr for tr in trajs if tr.task_id not in held]
        log(f"variant unseen-task: {', '.join(sorted(held))} held out of training and evaluated")
    expert_change = demos.action_change(trajs)
    parts = split(trajs, seed=cfg.seed, label_ratio=cfg.data.label_ratio, shots=cfg.data.shots)
    del trajs  # from here on the harness holds the hidden actions only inside `parts.hidden`
    spec = policy_spec(suite, cfg.data.image_size)
    log(f"split: {len(parts.labeled)} labelled / {len(parts.unlabeled)} unlabelled trajectories ({cfg.label_regime})")

    backbone, pretrained_key = make_policy(cfg, suite, spec, parts.labeled, log)
    cams = spec.obs.cameras
    labeled = LabeledDataset(parts.labeled, spec.instructions, cams, backbone.action_horizon, backbone.obs_window)
    set_determinism(cfg.seed, cfg.train.threads)  # pretraining (when it ran) must not shift this cell's randomness
    strategy = apply_peft(cfg, backbone, labeled)
    method: Method = make_method(cfg, backbone)
    device = resolve_device(cfg.train.device)
    method.to(device)
    log(f"device: {device} ({resolve_precision(cfg.train.precision, device)})")

    unlabeled = (
        UnlabeledDataset(parts.unlabeled, spec.instructions, cams, backbone.action_horizon, backbone.obs_window)
        if parts.unlabeled
        else None
    )
    lab_sampler = BatchSampler(labeled, cfg.train.batch_size, seed=cfg.seed * 1000 + 1, shift=cfg.train.augment_shift)
    unl_sampler = (
        BatchSampler(unlabeled, cfg.train.unlabeled_batch_size, seed=cfg.seed * 1000 + 2)
        if unlabeled is not None and method.uses_unlabeled
        else None
    )

    chash = cfg.config_hash()
    resume_id = tracker.find_unfinished(chash) if resume else None
    if resume and resume_id is None:
        log("resume: no interrupted run of this cell; starting a new one")
    commit, dirty = git_commit()
    tags = {
        "method": cfg.method,
        # a served policy's row carries the server's name for it (``remote:<name>``)
        "backbone": f"{cfg.backbone}:{backbone.row_name}" if getattr(backbone, "row_name", "") else cfg.backbone,
        "suite": cfg.suite,
        "labels": cfg.label_regime,
        "peft": cfg.peft,
        "seed": str(cfg.seed),
        "config_hash": chash,
        "group_hash": cfg.group_hash(),
        "overrides": cfg.overrides() or "-",
        "profile": cfg.profile,
        "variant": variant or "none",
        "eval_split": cfg.eval.split,
        "pretrained": pretrained_key,
        "git_commit": commit,
        "git_dirty": str(dirty),
        **{f"version.{k}": v for k, v in package_versions().items()},
        **{f"machine.{k}": v for k, v in machine(device).items()},
    }
    vname = f"-{variant}" if variant else ""
    run_id = tracker.start(
        tags,
        run_name=f"{cfg.method}-{cfg.backbone}-{cfg.suite}{vname}-{cfg.label_regime}-s{cfg.seed}",
        resume_id=resume_id,
    )
    ckpt_dir = sub("checkpoints") / chash / run_id
    log(f"mlflow run {run_id} ({'resumed' if resume_id else 'new'}) in {tracker.uri}")
    with tracker.ending():
        if resume_id is None:
            tracker.log_params(cfg.flat())
            tracker.log_params({f"protocol.{k}": v for k, v in suite.protocol().items()})
            train_ids = {tr.task_id for tr in [*parts.labeled, *parts.unlabeled]}
            tracker.log_params(
                {
                    "data.train_tasks": ",".join(t.id for t in tasks if t.id in train_ids),
                    "eval.tasks": ",".join(t.id for t in eval_tasks),
                }
            )
            tracker.log_params(
                {
                    "data.demo_file": str(demo_path),
                    "model.trainable_params": backbone.num_trainable(),
                    "peft.selected_layers": ",".join(getattr(strategy, "selected", [])) or "-",
                }
            )
        # Every cell with unlabelled frames is diagnosed: a method without pseudo-actions logs its
        # policy's own action error on them (the baseline a pseudo-label has to beat); a served
        # policy is not asked for 512 more predictions over the network.
        diagnose = (
            PseudoDiagnostics(unlabeled, parts.hidden, backbone.normalizer, cfg.seed)
            if unlabeled is not None and (method.uses_unlabeled or not getattr(backbone, "row_name", ""))
            else None
        )

        eval_timing: dict[str, float] = {}

        def closed_loop(m: Method, episodes: int, split: str, **extra) -> list[EpisodeRecord]:
            return evaluate(
                m.policy(),
                suite,
                eval_tasks,
                spec,
                episodes_per_task=episodes,
                parallel_envs=cfg.eval.parallel_envs,
                workers=cfg.eval.workers,
                variant=variant,
                image_size=cfg.data.image_size,
                max_episode_steps=cfg.eval.max_episode_steps,
                split=split,
                **({"timing": eval_timing} | extra),  # the evaluation's policy time (validation passes None)
            )

        def validate(m: Method) -> dict[str, float]:
            # The training RNG is put back afterwards: a learning curve must not change the run.
            rng = torch.get_rng_state()
            records = closed_loop(m, cfg.train.val_episodes_per_task, "val", timing=None)
            torch.set_rng_state(rng)
            return {f"val/{k}": v for k, v in success_metrics(records, suite.chain_length).items()}

        t0 = time.time()
        train_time = train(
            method,
            lab_sampler,
            unl_sampler,
            cfg.train,
            tracker,
            ckpt_dir,
            log,
            diagnose,
            validate if cfg.train.val_every else None,
            desc=f"train {cfg.method}",
        )
        earlier = max(0.0, train_time - (time.time() - t0))  # training seconds of interrupted attempts
        metrics = {
            "train_time_s": train_time,
            "trainable_params": float(backbone.num_trainable()),
            "trainable_ratio": backbone.num_trainable() / max(1, backbone.num_parameters()),  # a remote policy has none
            "model_mb": backbone.model_bytes() / 2**20,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        }
        metrics.update({f"expert_success/{k}": v for k, v in expert_rates.items()})
        metrics["expert/action_change"] = expert_change
        if diagnose is not None:
            metrics.update(diagnose(method))
        metrics.update(_start_gains(tracker, metrics))
        collapsed = _collapse_check(tracker, metrics, method, cfg.train.steps)
        if collapsed is not None:
            tracker.set_tags({"diagnostics.collapsed": str(collapsed).lower()})
            if collapsed:
                log(
                    "diagnostics: the latent codebook stayed at ONE code after warm-up (collapsed): its latent carries nothing"
                )

        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp)
            t1 = time.time()
            if cfg.eval.sequential_against:
                records, seq = sequential_records(cfg, tracker, eval_tasks, method, closed_loop, log)
                tracker.set_tags({"sequential.decision": seq.pop("decision")})
                metrics.update(seq)
            else:
                records = closed_loop(
                    method,
                    cfg.eval.episodes_per_task,
                    cfg.eval.split,
                    videos_per_task=cfg.eval.videos_per_task,
                    video_dir=out / "videos",
                )
            metrics["eval_time_s"] = time.time() - t1
            # the policy's part of the evaluation's wall time (the rest: simulators, rendering, bookkeeping)
            metrics["eval_policy_time_s"] = eval_timing.get("policy_s", 0.0)
            metrics.update(getattr(method.policy(), "eval_metrics", dict)())  # a remote policy's latency
            # The cell's working time (the sweep's estimates): this attempt, from start to the
            # end of evaluation, plus earlier attempts' training; not the wall clock between the
            # run's first start and its end, which counts the time an interrupted run lay waiting.
            metrics["cell_time_s"] = time.time() - started + earlier
            # This attempt's CPU seconds (its evaluation workers' included) and wall seconds: a cell
            # beside other jobs gets a smaller share of the machine's cores, so the sweep's estimates
            # can say what the measured cells would need at least alone (sweep.measured_durations).
            metrics["cpu_time_s"] = cpu_seconds() - cpu_started
            metrics["attempt_time_s"] = time.time() - started
            metrics.update(success_metrics(records, suite.chain_length))
            tracker.log_metrics(metrics, step=cfg.train.steps)
            write_artifacts(out, cfg, records, method, suite)
            write_selection_plot(out, diagnose, f"{cfg.method} / {cfg.backbone} / {cfg.suite}, seed {cfg.seed}")
            tracker.log_artifacts([(p, p.name if p.is_dir() else None) for p in sorted(out.iterdir())])
    return CellResult(run_id, records, metrics, chash, collapsed)


def sequential_records(cfg: RunConfig, tracker: Tracker, tasks: list, method: Method, closed_loop, log) -> tuple:
    """This cell's episodes against the baseline cell's (``eval.sequential_against``), one initial
    state of every task per round, until the sequential test decides or the evaluation's count is
    reached. Returns the records and what to log (``decision`` is taken out as a tag)."""
    from harness.api.errors import HarnessError
    from harness.evaluation.sequential import PairedSequentialTest

    key = cfg.eval.sequential_against
    runs = [r for r in tracker.finished_runs() if r.data.tags.get("config_hash") == key]
    if not runs:
        raise HarnessError(f"sequential evaluation: baseline cell {key} has no finished run in {tracker.uri}")
    base = max(runs, key=lambda r: r.info.end_time or 0)
    with tempfile.TemporaryDirectory() as tmp:
        rows = list(csv.DictReader(io.StringIO(tracker.artifact(base, "episodes.csv", tmp).read_text())))
    theirs = {(r["task"], int(r["init_index"])): r["success"] in ("True", "true", "1") for r in rows}
    n = cfg.eval.episodes_per_task
    test = PairedSequentialTest(cfg.eval.sequential_alpha, n * len(tasks), seed=cfg.seed)
    records: list[EpisodeRecord] = []
    for index in range(n):
        round_ = closed_loop(method, 1, cfg.eval.split, first_index=index)
        records += round_
        for r in round_:
            if (r.task, r.init_index) not in theirs:
                raise HarnessError(
                    f"sequential evaluation: baseline run {base.info.run_id} has no episode {r.task}/{r.init_index}"
                )
            test.update(theirs[(r.task, r.init_index)], r.success)
        if test.decision != "undecided":
            break
    v = test.verdict()
    log(f"sequential: {v.decision} vs baseline {base.info.run_id} after {len(records)} of {n * len(tasks)} episodes")
    order = {t.id: k for k, t in enumerate(tasks)}
    records.sort(key=lambda r: (order[r.task], r.init_index))
    return records, {
        "decision": v.decision,
        "sequential/decided": float(v.decided),
        "sequential/pairs": float(v.pairs),
        "sequential/episodes": float(len(records)),
        "sequential/episodes_saved": float(n * len(tasks) - len(records)),
    }


def _collapse_check(tracker: Tracker, final: dict[str, float], method: Method, steps: int) -> bool | None:
    """Whether the run's codebook stayed at one code at every diagnosis after the method's warm-up
    (its logged ``lam/codes_used`` history and the final diagnosis); None without a latent model."""
    if "lam/codes_used" not in final:
        return None
    tracker.flush()
    history = [(m.step, m.value) for m in tracker.client.get_metric_history(tracker.run_id, "lam/codes_used")]
    history.append((steps, final["lam/codes_used"]))
    return codebook_collapsed(history, int(getattr(method, "warmup_steps", 0)))


START_GAINS = ("pseudo/gain_over_student", "pseudo/gain_accepted")


def _start_gains(tracker: Tracker, final: dict[str, float]) -> dict[str, float]:
    """The gains over the student at the run's first diagnosis with pseudo-actions, from its logged
    history (a resumed run keeps its history), as ``pseudo/start_*``: by the end the student has
    trained on the labels, so a gain near 0 then says only that it fitted them; the first says what
    they knew when they began to teach. The final diagnosis stands in for a run too short for any
    other."""
    out = {}
    names = [n for n in START_GAINS if n in final]
    if names:
        tracker.flush()
    for name in names:
        history = sorted((m.step, m.value) for m in tracker.client.get_metric_history(tracker.run_id, name))
        out[name.replace("pseudo/", "pseudo/start_")] = history[0][1] if history else final[name]
    return out


class PseudoDiagnostics:
    """Pseudo-action quality against the hidden actions, on a fixed subset of unlabelled frames.

    Lives in the harness: the method only returns its pseudo-actions (and, where it filters or
    weights them, its per-frame score); the comparison with the true actions happens here. Errors
    are in the backbone's normalised [-1, 1] units. ``last`` keeps the latest (score, error) pairs
    for the run's scatter artifact.
    """

    def __init__(
        self, unlabeled: UnlabeledDataset, hidden: HiddenActions, normalizer, seed: int, max_frames: int = 512
    ) -> None:
        rng = np.random.default_rng(seed + 4242)
        n = len(unlabeled)
        self.idx = np.sort(rng.choice(n, size=min(n, max_frames), replace=False))
        self.batch = unlabeled.batch(self.idx)
        self.truth = torch.from_numpy(hidden.lookup(self.batch["traj_index"], self.batch["t"]))
        self.normalizer, self.seed = normalizer, seed
        self.last: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # score, error, accepted
        self._truth_normalized: torch.Tensor | None = None

    def __call__(self, method: Method) -> dict[str, float]:
        with torch.no_grad():
            labels = method.pseudo_actions(to_device(self.batch, model_device(method.student)))
        latent = self._latents(method)
        if labels is None:  # no pseudo-actions (yet): what the policy itself does on these frames
            return latent | {"pseudo/student_error": float(self._error(self._student_actions(method)).mean())}
        err = self._error(labels.actions)
        acc = labels.accepted.bool().cpu()
        out = {"pseudo/action_error": float(err.mean()), "pseudo/accept_ratio": float(acc.float().mean()), **latent}
        if acc.any():
            out["pseudo/error_accepted"] = float(err[acc].mean())
        if (~acc).any():
            out["pseudo/error_rejected"] = float(err[~acc].mean())
        out.update(against_student(err, self._error(self._student_actions(method)), acc))
        if labels.score is not None:
            score, error = labels.score.detach().float().cpu().numpy(), err.numpy()
            out.update(selection_metrics(score, error))
            self.last = (score, error, acc.numpy())
        return out

    def _error(self, actions: torch.Tensor) -> torch.Tensor:
        """(B,) mean absolute error of (B, A) suite-unit actions against the truth, normalised."""
        actions = actions.float().cpu()  # compared on the CPU, whatever the method ran on
        dev = self.normalizer.q01.device
        with torch.no_grad():
            if self._truth_normalized is None:  # the action statistics are fixed before training
                self._truth_normalized = self.normalizer.normalize(self.truth.to(dev)).cpu()
            return (self.normalizer.normalize(actions.to(dev)).cpu() - self._truth_normalized).abs().mean(-1)

    def _student_actions(self, method: Method) -> torch.Tensor:
        """The evaluated policy's own first actions on the diagnostic frames, as it would act on
        them now: in eval mode, on a forked RNG, with no graph, so training goes on exactly as it
        would without this diagnosis."""
        policy = method.policy()
        was_training = policy.training
        policy.eval()
        try:
            with torch.random.fork_rng(devices=[]), torch.inference_mode():
                pred = policy.predict(to_device(self.batch, model_device(policy)), with_confidence=False)
        finally:
            policy.train(was_training)
        return pred.actions[:, 0]

    def _latents(self, method: Method) -> dict[str, float]:
        """Codebook use and latent / state probe errors for a latent action method (else nothing)."""
        with torch.no_grad():
            codes = method.latent_codes(to_device(self.batch, model_device(method.student)))
        if codes is None:
            return {}
        truth = self.normalizer.normalize(self.truth.to(self.normalizer.q01.device)).cpu()
        index = None if codes.index is None else codes.index.cpu()
        return latent_metrics(
            codes.latent.cpu(), index, codes.codes, self.batch["state"], truth, self.batch["traj_index"], self.seed
        )


def against_student(label_error: torch.Tensor, student_error: torch.Tensor, accepted: torch.Tensor) -> dict[str, float]:
    """What the pseudo-actions know that the student does not, frame by frame: a label no closer
    to the truth than the student's own action can only pull the student towards what it already
    does (a teacher copied from the student starts there). ``pseudo/student_error`` is the
    student's error on the same frames; ``pseudo/gain_over_student`` its excess over the labels'
    (> 0: the labels are better on average), also over the accepted frames only;
    ``pseudo/better_than_student`` the share of frames whose label is closer than the student's
    action; ``pseudo/error_corr_student`` the Spearman correlation of the two errors (near 1: the
    labels fail where the student fails)."""
    from scipy.stats import spearmanr

    out = {
        "pseudo/student_error": float(student_error.mean()),
        "pseudo/gain_over_student": float((student_error - label_error).mean()),
        "pseudo/better_than_student": float((label_error < student_error).float().mean()),
    }
    if accepted.any():
        out["pseudo/gain_accepted"] = float((student_error - label_error)[accepted].mean())
    a, b = label_error.numpy(), student_error.numpy()
    out["pseudo/error_corr_student"] = float(spearmanr(a, b).statistic) if np.ptp(a) and np.ptp(b) else float("nan")
    return out


def selection_metrics(score: np.ndarray, error: np.ndarray) -> dict[str, float]:
    """How well a per-frame score picks good pseudo-actions: Spearman(score, error) (negative is
    good) and the AUROC of the score for "error below the median" (0.5: no better than chance).
    A constant score ranks nothing: both are NaN then, not a made-up 0 or 0.5."""
    from scipy.stats import rankdata, spearmanr

    if np.ptp(score) == 0 or np.ptp(error) == 0:
        return {"pseudo/selection_spearman": float("nan"), "pseudo/selection_auroc": float("nan")}
    good = error < np.median(error)
    n1, n0 = int(good.sum()), int((~good).sum())
    ranks = rankdata(score)  # ties share their mean rank: the Mann-Whitney form of the AUROC
    auroc = (ranks[good].sum() - n1 * (n1 + 1) / 2) / (n1 * n0) if n1 and n0 else float("nan")
    return {
        "pseudo/selection_spearman": float(spearmanr(score, error).statistic),
        "pseudo/selection_auroc": float(auroc),
    }


def write_selection_plot(out: Path, diagnose: PseudoDiagnostics | None, title: str) -> None:
    """``selection.png`` / ``selection.csv``: the method's score against the true pseudo-action error
    on the diagnostic frames at the end of training (only for methods that score their frames)."""
    if diagnose is None or diagnose.last is None:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    score, error, acc = diagnose.last
    with open(out / "selection.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["score", "error", "accepted"])
        writer.writerows(zip(score.tolist(), error.tolist(), acc.astype(int).tolist()))
    fig, ax = plt.subplots(figsize=(4.8, 3.6))
    ax.scatter(score[acc], error[acc], s=6, label="accepted")
    ax.scatter(score[~acc], error[~acc], s=6, label="rejected")
    ax.set_xlabel("method's score (higher: trusted)")
    ax.set_ylabel("pseudo-action error (normalised L1)")
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "selection.png", dpi=110)
    plt.close(fig)


def success_metrics(records: list[EpisodeRecord], chain_length: int = 0) -> dict[str, float]:
    """Success per task and its mean over tasks; for a suite scored by sub-tasks completed
    (``chain_length`` > 0) also CALVIN's average length with its bootstrap interval, the rate at
    which the first k sub-tasks succeed (k = 1..n), and per task the episodes that completed
    exactly k (``completed/<task>/<k>``, what the leaderboard aggregates over seeds)."""
    by_task: dict[str, list[bool]] = defaultdict(list)
    for r in records:
        by_task[r.task].append(r.success)
    out = {}
    for task, s in by_task.items():
        out[f"success/{task}"] = float(np.mean(s))
        out[f"episodes/{task}"] = float(len(s))
    out["success_mean"] = float(np.mean([np.mean(s) for s in by_task.values()]))
    out["episodes_total"] = float(len(records))
    if chain_length:
        out.update(chain_metrics(records, chain_length))
    return out


def chain_metrics(records: list[EpisodeRecord], chain_length: int) -> dict[str, float]:
    """Average number of sub-tasks completed (mean over tasks) and the chain success rates."""
    from harness.evaluation.stats import bootstrap_chain_length

    hist: dict[str, np.ndarray] = {}
    for r in records:
        hist.setdefault(r.task, np.zeros(chain_length + 1))[min(r.completed, chain_length)] += 1
    est = bootstrap_chain_length([hist])
    out = {"avg_len": est.mean, "avg_len_ci_low": est.low, "avg_len_ci_high": est.high}
    for k in range(1, chain_length + 1):
        out[f"chain_success/{k}"] = float(np.mean([h[k:].sum() / h.sum() for h in hist.values()]))
    for task, h in hist.items():
        out.update({f"completed/{task}/{k}": float(c) for k, c in enumerate(h)})
    return out


def write_artifacts(out: Path, cfg: RunConfig, records: list[EpisodeRecord], method: Method, suite) -> None:
    from safetensors.torch import save_file

    from harness.api.files import write_atomically

    (out / "config.json").write_text(
        json.dumps({"config": cfg.to_dict(), "sources": cfg.provenance}, indent=2, default=str)
    )
    (out / "protocol.json").write_text(json.dumps(suite.protocol(), indent=2))
    with open(out / "episodes.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["task", "init_index", "seed", "steps", "success", "completed"])
        writer.writeheader()
        for r in records:
            writer.writerow(r.to_dict())
    weights = {k: v.detach().cpu().contiguous().clone() for k, v in method.policy().state_dict().items()}
    write_atomically(out / "policy.safetensors", lambda tmp: save_file(weights, str(tmp)))


def summary_rows(records: list[EpisodeRecord]) -> list[tuple[str, int, int, float, float, float]]:
    """(task, successes, episodes, rate, ci_low, ci_high) per task."""
    by_task: dict[str, list[bool]] = defaultdict(list)
    for r in records:
        by_task[r.task].append(r.success)
    rows = []
    for task, s in by_task.items():
        k, n = int(sum(s)), len(s)
        lo, hi = wilson(k, n)
        rows.append((task, k, n, k / n, lo, hi))
    return rows
