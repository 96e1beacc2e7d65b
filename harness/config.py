"""Run configuration: harness sections plus each plug-in's own config dataclass.

Resolution order (later wins): dataclass defaults < the suite's own ``defaults`` < profile <
``--set key=value`` < explicit CLI flags. Every size is a config value, addressed by a dotted key: ``train.steps``,
``data.image_size``, ``backbone.d_model``, ``method.warmup_fraction``, ``suite.camera`` ...
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from harness.api.errors import UsageError
from harness.api.registry import BACKBONES, METHODS, PEFT, SUITES, Registry, load_plugins
from harness.api.specs import OPTIMIZER_IMPLS

PROFILES = ("smoke", "default", "paper")


@dataclass
class DataConfig:
    """Demonstrations and the labelled/unlabelled split."""

    demos_per_task: int = 10
    image_size: int = 64
    label_ratio: float | None = 0.2  # fraction of trajectories per task that keep their actions
    shots: int | None = None  # labelled trajectories per task; replaces label_ratio when set
    workers: int = 2  # processes rolling the expert (one task each at a time); 0: this process
    tasks: str | None = None  # comma-separated subset of the suite's task ids; None: every task


@dataclass
class TrainConfig:
    """Optimisation of the method (sizes, learning rate, checkpointing)."""

    steps: int = 1500
    batch_size: int = 32
    unlabeled_batch_size: int = 32  # FixMatch's mu = unlabeled_batch_size / batch_size (1 here; Sohn et al. use 7)
    lr: float = 5e-4
    schedule: str = "constant"  # after warm-up: "constant" or "cosine" (decays to 0 at the last step)
    warmup_steps: int = 0  # linear learning-rate warm-up
    augment_shift: int = 0  # labelled images shifted by up to this many pixels (at 64 px) for every method
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    checkpoint_every: int = 250
    diagnose_every: int | None = None  # pseudo-action diagnostics; None: at every checkpoint
    log_every: int = 25
    threads: int = 2
    # CPU kernels (harness/kernels.py): "native" (what torch picks for this CPU) or "portable" (the
    # same numbers on every x86-64 machine at the same threads, slower; the command re-executes itself).
    cpu_kernels: str = "native"
    # AdamW's implementation (methods/base.py): "auto" (multi-tensor: the same numbers as "loop" on
    # the CPU, bit for bit), "loop", "foreach", or "fused" (faster; different rounding, so a cell with
    # it has its own key). Pretraining always uses "auto".
    optimizer_impl: str = "auto"
    # Where the policy trains and acts (harness/device.py): auto (CUDA when torch sees a GPU, else
    # the CPU), cpu, cuda, cuda:N; and autocast precision: auto (bf16 on CUDA, fp32 on the CPU), fp32, bf16.
    device: str = "auto"
    precision: str = "auto"
    # Closed-loop success on the validation initial states every N steps (None: never), logged as
    # val/success_mean: a learning curve that never looks at the evaluation states.
    val_every: int | None = None
    val_episodes_per_task: int = 5


@dataclass
class EvalConfig:
    """Closed-loop evaluation in the simulator."""

    episodes_per_task: int = 10
    parallel_envs: int = 10  # episodes stepped together (the policy's batch); results do not depend on it
    workers: int = 2  # subprocesses stepping the envs, parallel_envs / workers each; 0: this process
    variant: str | None = None  # robustness variant of the suite (evaluation only); None: as trained
    videos_per_task: int = 1
    max_episode_steps: int | None = None  # None: the suite's own per-task limit
    # Initial states evaluated: "eval" (the reported ones) or "val" (disjoint validation states, for
    # choosing a recipe without looking at the evaluation states).
    split: str = "eval"
    # Sequential evaluation (``harness sweep --sequential``): the config hash of a baseline cell whose
    # finished run this cell is compared with pair by pair on the same initial states, stopping once
    # the sequential test (harness/evaluation/sequential.py) decides at ``sequential_alpha``.
    sequential_against: str = ""
    sequential_alpha: float = 0.05


EVAL_SPLITS = ("eval", "val")


@dataclass
class PretrainConfig:
    """Pretraining of the backbone on the suite's source tasks (all labels), cached by config key."""

    use: bool = True  # adapt from the pretrained checkpoint (pretrained first when missing)
    demos_per_task: int = 10
    steps: int = 1000
    batch_size: int = 32
    lr: float = 5e-4


SECTIONS: dict[str, type] = {"data": DataConfig, "train": TrainConfig, "eval": EvalConfig, "pretrain": PretrainConfig}
PLUGIN_KINDS: dict[str, Registry] = {"method": METHODS, "backbone": BACKBONES, "suite": SUITES, "peft": PEFT}

# Harness-level profile overrides. Plug-ins add their own through ``Config.PROFILES``.
PROFILE_OVERRIDES: dict[str, dict[str, Any]] = {
    "smoke": {
        "data.demos_per_task": 4,
        "data.image_size": 32,
        "data.label_ratio": 0.5,
        "train.steps": 40,
        "train.batch_size": 16,
        "train.unlabeled_batch_size": 16,
        "train.checkpoint_every": 20,
        "train.log_every": 10,
        "eval.episodes_per_task": 2,
        "eval.parallel_envs": 2,
        "eval.workers": 0,  # a smoke cell is too short to pay for spawning env processes
        "data.workers": 0,
        "eval.max_episode_steps": 25,  # a smoke policy rarely finishes; the plumbing is what is checked
        "pretrain.demos_per_task": 2,
        "pretrain.steps": 30,
        "pretrain.batch_size": 16,
    },
    "default": {},
    "paper": {
        "data.demos_per_task": 50,
        "data.image_size": 128,
        "train.steps": 30000,
        "train.batch_size": 64,
        "train.unlabeled_batch_size": 64,
        "train.checkpoint_every": 1000,
        "train.log_every": 100,
        "eval.episodes_per_task": 50,
        "eval.parallel_envs": 25,
        "pretrain.demos_per_task": 50,
        "pretrain.steps": 20000,
        "pretrain.batch_size": 64,
    },
}

DEFAULT_CELL = {
    "method.name": "supervised",
    "backbone.name": "openvla",
    "suite.name": "dmc-reacher",
    "peft.name": "full",
}

# Keys that change how a run is presented or checkpointed, not its numbers: left out of the hash.
NON_RESULT_KEYS = frozenset(
    {
        "profile",
        "eval.videos_per_task",
        "eval.parallel_envs",
        "eval.workers",
        "data.workers",
        "train.log_every",
        "train.checkpoint_every",
        "train.diagnose_every",
        "train.val_every",
        "train.val_episodes_per_task",
        "backbone.timeout_s",  # the remote backbone's: how long to wait, and where its key is
        "backbone.api_key_env",
        "method.teacher_timeout_s",
    }
)


def _type_of(cls: type, name: str) -> Any:
    return typing.get_type_hints(cls)[name]


def _parse_value(raw: str, annotation: Any, key: str) -> Any:
    """Parse a ``--set`` string into the field's declared type; a bad value is one clear line."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and raw.lower() in ("none", "null", ""):
            return None
        inner = [a for a in args if a is not type(None)]
        return _parse_value(raw, inner[0], key)
    try:
        if annotation is bool:
            low = raw.lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if annotation is int:
            return int(raw)
        if annotation is float:
            return float(raw)
        if annotation is str:
            return raw
        if origin in (tuple, list):
            items = [s for s in raw.strip("()[]").split(",") if s.strip()]
            elem = args[0] if args else str
            parsed = [_parse_value(s.strip(), elem, key) for s in items]
            return tuple(parsed) if origin is tuple else parsed
    except ValueError:
        pass
    else:
        return raw
    raise UsageError(f"--set {key}={raw!r}: expected a value of type {getattr(annotation, '__name__', annotation)}")


def parse_set(items: list[str] | None) -> dict[str, str]:
    """``["a.b=1", ...]`` -> ``{"a.b": "1"}``; a malformed item is one clear line."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key or "." not in key and key not in ("seed",):
            raise UsageError(f"malformed --set {item!r}: expected section.key=value, e.g. train.steps=200")
        out[key] = value.strip()
    return out


@dataclass
class RunConfig:
    """A fully resolved cell configuration."""

    method: str
    backbone: str
    suite: str
    peft: str
    seed: int
    profile: str
    data: DataConfig
    train: TrainConfig
    eval: EvalConfig
    pretrain: PretrainConfig
    method_cfg: Any
    backbone_cfg: Any
    suite_cfg: Any
    peft_cfg: Any
    provenance: dict[str, str] = field(default_factory=dict)  # key -> where its value came from

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict: the resolved config as printed, logged and hashed."""
        out: dict[str, Any] = {"seed": self.seed, "profile": self.profile}
        for kind in PLUGIN_KINDS:
            cfg = getattr(self, f"{kind}_cfg")
            out[kind] = {"name": getattr(self, kind), **(dataclasses.asdict(cfg) if cfg is not None else {})}
        for name in SECTIONS:
            out[name] = dataclasses.asdict(getattr(self, name))
        return out

    def flat(self) -> dict[str, Any]:
        """Flattened ``section.key -> value`` mapping (MLflow params)."""
        return flatten(self.to_dict())

    @property
    def label_regime(self) -> str:
        """``shots=5`` or ``ratio=0.1``: the label regime as recorded in tags and the leaderboard."""
        if self.data.shots is not None:
            return f"shots={self.data.shots}"
        return f"ratio={self.data.label_ratio:g}"

    def _result_flat(self) -> dict[str, Any]:
        """The values that can change a cell's numbers. Device and precision count as what they
        resolve to on this machine, and not at all when that is the CPU in fp32: a CPU cell keeps
        the key it had before the harness knew about devices, and a GPU run is another cell."""
        flat = {k: v for k, v in self.flat().items() if k not in NON_RESULT_KEYS}
        from harness.device import resolve_device, resolve_precision

        device = resolve_device(self.train.device)
        precision = resolve_precision(self.train.precision, device)
        del flat["train.device"], flat["train.precision"]
        if device.type != "cpu" or precision != "fp32":
            flat["train.device"], flat["train.precision"] = device.type, precision
        for key, before in SINCE_ADDED.items():
            if key in flat and flat[key] == before:
                del flat[key]
        for key, (switch, on) in ONLY_WITH.items():
            if key in flat and flat.get(switch, SINCE_ADDED.get(switch)) != on:
                del flat[key]  # it changes nothing while its switch is off
        return flat

    def config_hash(self) -> str:
        """Content key of the cell: everything that can change its numbers, nothing else."""
        blob = json.dumps(self._result_flat(), sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def group_hash(self) -> str:
        """The cell's key without its seed: runs sharing it are seeds of one configuration."""
        flat = {k: v for k, v in self._result_flat().items() if k != "seed"}
        blob = json.dumps(flat, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def overrides(self) -> str:
        """The ``--set`` values that change results, as ``key=value`` (a short label for tables)."""
        return ",".join(
            f"{k}={v}"
            for k, v in sorted(self.flat().items())
            if self.provenance.get(k) == "--set" and k not in NON_RESULT_KEYS
        )


# Settings added after cells were logged, with the value that does what the harness did before
# they existed: at that value they stay out of the key, so finished cells (and carried stores)
# still count. Another value is another cell.
SINCE_ADDED = {
    "suite.visual_max_faces": 0,
    "suite.antialias": True,
    "suite.shift": "cold",
    "suite.target_gain": 1.0,
    "suite.target_turn": 0.0,
    # the latent action models' first objective and action decoder (issue 33)
    "method.objective": "frame",
    "method.decoder_inputs": "latent+state",
    "train.cpu_kernels": "native",  # issue 38
    "train.optimizer_impl": "auto",  # issue 37
    "eval.sequential_against": "",  # issue 35
    "eval.sequential_alpha": 0.05,
    "method.teacher_url": "",  # pseudoaction's remote teacher (issue 34)
    "method.teacher_keymap": "harness",
    "suite.pictures": True,  # the only value a run takes (False builds envs for checks)
    # standardised by BatchNorm's batch statistics before 2026-12-24's running statistics
    "method.standardize_stats": "batch",
    "method.standardize": False,  # state-pseudo's regressor and the latent action models read raw proprio states before (issue 33)
}


# Settings that matter only while another one has a value: out of the key otherwise.
ONLY_WITH = {"method.standardize_stats": ("method.standardize", True)}


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = list(v) if isinstance(v, tuple) else v
    return out


def _valid_keys(kind_classes: dict[str, type | None]) -> list[str]:
    keys = ["seed"]
    for section, cls in {**SECTIONS, **kind_classes}.items():
        if section in PLUGIN_KINDS:
            keys.append(f"{section}.name")
        if cls is not None:
            keys += [f"{section}.{f.name}" for f in dataclasses.fields(cls)]
    return keys


def resolve(
    *, profile: str = "default", overrides: Mapping[str, str] | None = None, flags: Mapping[str, Any] | None = None
) -> RunConfig:
    """Resolve a cell: defaults < profile < ``overrides`` (strings from --set) < ``flags`` (typed)."""
    if profile not in PROFILES:
        close = difflib.get_close_matches(profile, PROFILES, n=1, cutoff=0.0)
        raise UsageError(
            f"unknown profile {profile!r}; valid profiles: {', '.join(PROFILES)}; did you mean {close[0]!r}?"
        )
    overrides = dict(overrides or {})
    flags = {k: v for k, v in (flags or {}).items() if v is not None}

    # Plug-in names first: they decide which config dataclasses exist (loaded here, idempotently, so a
    # script or a benchmark that never ran the CLI resolves the same config).
    load_plugins()
    names: dict[str, str] = {}
    for kind, registry in PLUGIN_KINDS.items():
        key = f"{kind}.name"
        name = flags.get(key, overrides.get(key, DEFAULT_CELL[key]))
        names[kind] = registry.get(name).name
    plugin_classes = {kind: PLUGIN_KINDS[kind].get(names[kind]).config_cls for kind in PLUGIN_KINDS}

    values: dict[str, Any] = {}
    provenance: dict[str, str] = {}
    for section, cls in {**SECTIONS, **plugin_classes}.items():
        if cls is None:
            continue
        for f in dataclasses.fields(cls):
            values[f"{section}.{f.name}"] = getattr(cls(), f.name)
            provenance[f"{section}.{f.name}"] = "default"
    values["seed"], provenance["seed"] = 0, "default"
    values["profile"], provenance["profile"] = profile, "default" if profile == "default" else "flag"

    # A suite's own defaults for harness keys (its demonstrations, steps ...) sit under every profile:
    # the smoke and paper profiles still decide their sizes.
    suite_cls = SUITES.get(names["suite"]).cls
    suite_defaults = dict(getattr(suite_cls, "defaults", {}) or {})
    # ... and so do its target shift's (``suite.shift``, from a flag, --set or the suite's defaults).
    shift = str(flags.get("suite.shift", overrides.get("suite.shift", suite_defaults.get("suite.shift", "cold"))))
    shift_defaults = dict((getattr(suite_cls, "shift_defaults", {}) or {}).get(shift, {}))
    layers: list[tuple[str, dict[str, Any], bool]] = [
        (f"suite:{names['suite']}", suite_defaults, False),
        (f"suite:{names['suite']}:{shift}", shift_defaults, False),
        (f"profile:{profile}", dict(PROFILE_OVERRIDES[profile]), False),
    ]
    for kind, cls in plugin_classes.items():
        plugin_profile = getattr(cls, "PROFILES", {}).get(profile, {}) if cls is not None else {}
        layers.append((f"profile:{profile}", {f"{kind}.{k}": v for k, v in plugin_profile.items()}, False))
    layers.append(("--set", overrides, True))
    layers.append(("flag", flags, False))

    valid = _valid_keys(plugin_classes)
    for source, layer, from_strings in layers:
        for key, value in layer.items():
            if key.endswith(".name") and key.split(".")[0] in PLUGIN_KINDS:
                continue
            if key not in values:
                close = difflib.get_close_matches(key, valid, n=1, cutoff=0.0)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise UsageError(f"unknown config key {key!r} (from {source}){hint}")
            if from_strings:
                section, _, name = key.partition(".")
                cls = SECTIONS.get(section) or plugin_classes.get(section)
                annotation = int if key == "seed" else _type_of(cls, name)
                value = _parse_value(value, annotation, key)
            values[key] = value
            provenance[key] = source

    def build(section: str, cls: type | None) -> Any:
        if cls is None:
            return None
        return cls(**{f.name: values[f"{section}.{f.name}"] for f in dataclasses.fields(cls)})

    # --shots and --label-ratio are exclusive; the later layer's choice replaces the other.
    data = build("data", DataConfig)
    if data.shots is not None:
        ratio_src, shots_src = provenance["data.label_ratio"], provenance["data.shots"]
        if ratio_src == shots_src == "flag":
            raise UsageError("give either --label-ratio or --shots, not both")
        if ratio_src == "flag" or (ratio_src == "--set" and shots_src != "flag"):
            data.shots = None
        else:
            data.label_ratio = None
    cfg = RunConfig(
        **names,  # method, backbone, suite, peft: each kind's registered name
        seed=int(values["seed"]),
        profile=profile,
        data=data,
        train=build("train", TrainConfig),
        eval=build("eval", EvalConfig),
        pretrain=build("pretrain", PretrainConfig),
        method_cfg=build("method", plugin_classes["method"]),
        backbone_cfg=build("backbone", plugin_classes["backbone"]),
        suite_cfg=build("suite", plugin_classes["suite"]),
        peft_cfg=build("peft", plugin_classes["peft"]),
        provenance=provenance,
    )
    validate(cfg)
    return cfg


def from_dict(saved: Mapping[str, Any]) -> RunConfig:
    """The config a run logged (``config.json``'s ``config``: :meth:`RunConfig.to_dict`) as a
    :class:`RunConfig` again, validated. JSON turned tuples into lists; they are tuples again."""

    def build(cls: type | None, values: Mapping[str, Any], section: str) -> Any:
        if cls is None:
            return None
        hints = typing.get_type_hints(cls)
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name not in values:
                continue  # a setting added since the run: its default is what the run did
            v = values[f.name]
            hint = hints[f.name]
            tuple_typed = any(typing.get_origin(h) is tuple for h in (hint, *typing.get_args(hint)))
            kwargs[f.name] = tuple(v) if isinstance(v, list) and tuple_typed else v
        unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)} - {"name"})
        if unknown:
            raise UsageError(f"saved config has {section} keys this harness does not know: {', '.join(unknown)}")
        return cls(**kwargs)

    names = {kind: PLUGIN_KINDS[kind].get(saved[kind]["name"]).name for kind in PLUGIN_KINDS}
    cfg = RunConfig(
        **names,  # method, backbone, suite, peft: each kind's registered name
        seed=int(saved["seed"]),
        profile=str(saved.get("profile", "default")),
        **{name: build(cls, saved[name], name) for name, cls in SECTIONS.items()},
        **{f"{k}_cfg": build(PLUGIN_KINDS[k].get(names[k]).config_cls, saved[k], k) for k in PLUGIN_KINDS},
        provenance={},
    )
    validate(cfg)
    return cfg


def selected_tasks(suite, spec: str | None) -> list:
    """The suite's tasks named by ``data.tasks`` (comma-separated ids, in that order); all when None."""
    tasks = suite.tasks()
    if not spec:
        return tasks
    by_id = {t.id: t for t in tasks}
    wanted = [tid.strip() for tid in spec.split(",")]
    for tid in wanted:
        if tid not in by_id:
            raise UsageError(f"unknown task {tid!r} in data.tasks for suite {suite.name}; valid: {', '.join(by_id)}")
    return [by_id[tid] for tid in wanted]


def cell_tasks(cfg: RunConfig, suite) -> tuple[list, list]:
    """(training tasks, evaluation tasks) of a cell; checked before anything is built."""
    tasks = selected_tasks(suite, cfg.data.tasks)
    if cfg.eval.variant != "unseen-task":
        return tasks, tasks
    eval_tasks = [t for t in suite.heldout_tasks() if t in tasks]
    if not eval_tasks or len(eval_tasks) == len(tasks):
        raise UsageError(
            f"variant unseen-task needs held-out and training tasks among {', '.join(t.id for t in tasks)}; "
            f"held out: {', '.join(t.id for t in suite.heldout_tasks())}"
        )
    return tasks, eval_tasks


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise UsageError(message)


def validate(cfg: RunConfig) -> None:
    """Range checks; each failure names the bad value and what is allowed."""
    d, t, e = cfg.data, cfg.train, cfg.eval
    _require(cfg.seed >= 0, f"seed {cfg.seed} must be >= 0")
    if d.shots is None:
        _require(d.label_ratio is not None, "no label regime: set --label-ratio in (0, 1] or --shots >= 1")
        _require(0.0 < d.label_ratio <= 1.0, f"label ratio {d.label_ratio:g} is outside (0, 1]")
    else:
        _require(d.shots >= 1, f"shots {d.shots} must be >= 1")
        # Checked here, before any demonstration is rolled (the split checks each task's count again).
        _require(
            d.shots <= d.demos_per_task,
            f"--shots {d.shots} exceeds data.demos_per_task {d.demos_per_task}; "
            f"raise data.demos_per_task to at least {d.shots}",
        )
    _require(d.demos_per_task >= 1, f"data.demos_per_task {d.demos_per_task} must be >= 1")
    _require(d.image_size >= 16, f"data.image_size {d.image_size} must be >= 16")
    _require(t.steps >= 1, f"train.steps {t.steps} must be >= 1")
    _require(t.batch_size >= 1, f"train.batch_size {t.batch_size} must be >= 1")
    _require(t.unlabeled_batch_size >= 1, f"train.unlabeled_batch_size {t.unlabeled_batch_size} must be >= 1")
    _require(t.lr > 0, f"train.lr {t.lr:g} must be > 0")
    from harness.api.method import SCHEDULES

    _require(t.schedule in SCHEDULES, f"unknown train.schedule {t.schedule!r}; valid: {', '.join(SCHEDULES)}")
    _require(t.warmup_steps >= 0, f"train.warmup_steps {t.warmup_steps} must be >= 0")
    _require(t.augment_shift >= 0, f"train.augment_shift {t.augment_shift} must be >= 0")
    _require(t.checkpoint_every >= 1, f"train.checkpoint_every {t.checkpoint_every} must be >= 1")
    _require(t.diagnose_every is None or t.diagnose_every >= 1, f"train.diagnose_every {t.diagnose_every} must be >= 1")
    _require(t.log_every >= 1, f"train.log_every {t.log_every} must be >= 1")
    _require(t.val_every is None or t.val_every >= 1, f"train.val_every {t.val_every} must be >= 1")
    _require(t.val_episodes_per_task >= 1, f"train.val_episodes_per_task {t.val_episodes_per_task} must be >= 1")
    _require(t.threads >= 1, f"train.threads {t.threads} must be >= 1")
    _require(
        t.optimizer_impl in OPTIMIZER_IMPLS,
        f"unknown train.optimizer_impl {t.optimizer_impl!r}; valid: {', '.join(OPTIMIZER_IMPLS)}",
    )
    from harness.kernels import KERNELS

    _require(t.cpu_kernels in KERNELS, f"unknown train.cpu_kernels {t.cpu_kernels!r}; valid: {', '.join(KERNELS)}")
    from harness.device import check_device, resolve_device, resolve_precision

    check_device(t.device)
    resolve_precision(t.precision, resolve_device(t.device))
    p = cfg.pretrain
    _require(p.demos_per_task >= 1, f"pretrain.demos_per_task {p.demos_per_task} must be >= 1")
    _require(p.steps >= 1, f"pretrain.steps {p.steps} must be >= 1")
    _require(p.batch_size >= 1, f"pretrain.batch_size {p.batch_size} must be >= 1")
    _require(p.lr > 0, f"pretrain.lr {p.lr:g} must be > 0")
    _require(e.episodes_per_task >= 1, f"eval.episodes_per_task {e.episodes_per_task} must be >= 1")
    _require(e.parallel_envs >= 1, f"eval.parallel_envs {e.parallel_envs} must be >= 1")
    _require(e.videos_per_task >= 0, f"eval.videos_per_task {e.videos_per_task} must be >= 0")
    _require(
        e.max_episode_steps is None or e.max_episode_steps >= 1,
        f"eval.max_episode_steps {e.max_episode_steps} must be >= 1",
    )
    _require(e.split in EVAL_SPLITS, f"unknown eval.split {e.split!r}; valid: {', '.join(EVAL_SPLITS)}")
    _require(0 < e.sequential_alpha < 0.5, f"eval.sequential_alpha {e.sequential_alpha:g} must be in (0, 0.5)")
    for kind in PLUGIN_KINDS:
        plugin_cfg = getattr(cfg, f"{kind}_cfg")
        check = getattr(plugin_cfg, "validate", None)
        if check is not None:
            check()
    suite = SUITES.get(cfg.suite).cls(cfg.suite_cfg)  # plain data: no simulator is loaded
    suite.check_variant(e.variant)
    shift = getattr(cfg.suite_cfg, "shift", "cold")
    _require(
        shift in suite.shifts, f"unknown suite.shift {shift!r} for suite {cfg.suite}; valid: {', '.join(suite.shifts)}"
    )
    cell_tasks(cfg, suite)
    _require(
        cfg.pretrain.use or not METHODS.get(cfg.method).cls.needs_pretrained,
        f"method {cfg.method} evaluates a pretrained backbone; it cannot run with pretrain.use=false",
    )
    backbone_cls = BACKBONES.get(cfg.backbone).cls
    _require(
        not getattr(backbone_cls, "evaluation_only", False) or not METHODS.get(cfg.method).cls.trains,
        f"backbone {cfg.backbone} is evaluation-only: method {cfg.method} trains it; use --method zero-shot",
    )
    supported = backbone_cls.supported_peft()
    _require(
        cfg.peft in supported,
        f"peft {cfg.peft} needs the backbone capabilities "
        f"{', '.join(backbone_cls.missing_capabilities(cfg.peft)) if cfg.peft in PEFT else '?'}; backbone "
        f"{cfg.backbone} supports: {', '.join(supported)}",
    )
    # Before any demonstration is rolled: a plug-in suite without source tasks cannot pretrain.
    _require(
        not cfg.pretrain.use or bool(suite.source_tasks()),
        f"suite {cfg.suite} defines no source tasks to pretrain on; set pretrain.use=false",
    )
