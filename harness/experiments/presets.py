"""Sweep presets: one per table of the reference paper, each a list of cells.

A preset fixes the *shape* of a table (which rows, which columns); ``--suites``, ``--backbones``,
``--methods``, ``--seeds`` and ``--profile`` narrow or widen it. Every cell is a :class:`CellSpec`
whose key is the resolved config's content hash, so a sweep and a report find the same runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from harness.api.errors import UsageError

LIBERO = ("libero-spatial", "libero-object", "libero-goal", "libero-long")
SIMPLER = ("simpler-pick", "simpler-move", "simpler-drawer")
DMC = ("dmc-reacher", "dmc-reacher-hard", "dmc-point-mass", "dmc-cartpole")
BACKBONES_ALL = ("octo", "openvla", "openvla-oft", "pi0-fast", "pi0", "gr00t")
SSL_BASELINES = ("pseudoaction", "meanteacher", "fixmatch", "lam-pseudo", "lara-align", "idm-pseudo", "state-pseudo")
# The first latent action models (before issue 33): the plain next-frame MSE at 16 px, with an action
# decoder that also read the proprio state. Their codebooks collapsed to one code in every run; the
# rows stay in the many-model table, marked, beside the fixed models.
LAM_V1_SETS = (
    ("method.codes", "16"),
    ("method.recon_size", "16"),
    ("method.objective", "frame"),
    ("method.decoder_inputs", "latent+state"),
    ("method.standardize", "false"),
)
# The first State-Pseudo (before 2026-12-24): its regressor read the raw proprio state. On LIBERO's
# states (standard deviations 0.004-0.1) it fitted little in a warm cell's 750 steps, and its row
# scored 0%; the row stays beside the standardised one.
STATE_V1_SETS = (("method.standardize", "false"),)
# The second State-Pseudo (2026-12-24): standardised by BatchNorm's batch statistics, which scale
# each batch of 32 by its own statistics (methods.dynamics.RunningStandardize says what that cost).
STATE_V2_SETS = (("method.standardize_stats", "batch"),)
# The latent action models with standardised proprio inputs (methods.latent.LatentConfig says why
# they are not the default).
LAM_STD_SETS = (("method.standardize", "true"),)
ZERO, SUP, SEMI = "zero-shot", "supervised", "semi-supervised"  # the paper's row groups


@dataclass(frozen=True)
class CellSpec:
    """One cell of a sweep: what ``harness run`` gets, plus the row/column it fills in its table."""

    method: str
    backbone: str
    suite: str
    peft: str = "full"
    label_ratio: float | None = 0.1
    shots: int | None = None
    variant: str | None = None
    seed: int = 0
    sets: tuple[tuple[str, str], ...] = ()  # extra --set overrides (ablation switches)
    row: str = ""  # the table row this cell belongs to (e.g. "SemiVLA + LoRA")
    group: str = SUP  # zero-shot | supervised | semi-supervised
    column: str = ""  # the table column (a suite, a label ratio, a variant ...)

    def flags(self) -> dict:
        return {
            "method.name": self.method,
            "backbone.name": self.backbone,
            "suite.name": self.suite,
            "peft.name": self.peft,
            "data.label_ratio": self.label_ratio,
            "data.shots": self.shots,
            "seed": self.seed,
            "eval.variant": self.variant,
        }

    def resolve(self, profile: str, extra: dict[str, str] | None = None):
        from harness.config import resolve

        return resolve(profile=profile, overrides={**dict(self.sets), **(extra or {})}, flags=self.flags())

    def cli_args(self, profile: str, extra: dict[str, str] | None = None) -> list[str]:
        args = [
            "run",
            "--method",
            self.method,
            "--backbone",
            self.backbone,
            "--suite",
            self.suite,
            "--peft",
            self.peft,
            "--seed",
            str(self.seed),
            "--profile",
            profile,
        ]
        args += ["--shots", str(self.shots)] if self.shots is not None else ["--label-ratio", str(self.label_ratio)]
        if self.variant:
            args += ["--variant", self.variant]
        for k, v in (*self.sets, *(extra or {}).items()):
            args += ["--set", f"{k}={v}"]
        return args

    def label(self) -> str:
        regime = f"shots={self.shots}" if self.shots is not None else f"ratio={self.label_ratio:g}"
        bits = [self.method, self.backbone, self.peft, self.suite, regime, f"seed={self.seed}"]
        if self.variant:
            bits.append(self.variant)
        bits += [f"{k}={v}" for k, v in self.sets]
        return " ".join(bits)


@dataclass
class Preset:
    """A table of the paper as a generator of cells, with its caption and column axis."""

    name: str
    caption: str
    columns: str  # what the columns are: "suite", "label_ratio", "shots", "variant"
    build: Callable[[Options], list[CellSpec]]
    default_suites: tuple[str, ...] = LIBERO
    # A table the report puts first and writes as ``<name>.csv`` (see :mod:`harness.experiments.headroom`).
    summary: Callable[[list], dict] | None = None


@dataclass
class Options:
    """What the sweep's command line narrows a preset to."""

    suites: tuple[str, ...] = ()
    backbones: tuple[str, ...] = ()
    methods: tuple[str, ...] = ()
    seeds: int = 1
    rows: tuple[str, ...] = ()  # table rows to keep, by label

    def seed_list(self) -> range:
        return range(self.seeds)


PEFT_NAMES = {
    "linear-probe": "Linear Probe",
    "adapter": "Adapter",
    "lora": "LoRA",
    "qlora": "QLoRA",
    "selective-lora": "Selective LoRA",
    "full": "Full FT",
}
METHOD_NAMES = {
    "supervised": "{backbone}",
    "semivla": "SemiVLA",
    "pseudoaction": "PseudoAction-VLA",
    "meanteacher": "MeanTeacher-VLA",
    "fixmatch": "FixMatch-VLA",
    "lam-pseudo": "LAM-Pseudo",
    "lara-align": "LARA-style Align",
    "idm-pseudo": "IDM-Pseudo",
    "state-pseudo": "State-Pseudo",
    "zero-shot": "{backbone} Zero-shot",
}


def _name(method: str, backbone: str, peft: str | None = None) -> str:
    base = METHOD_NAMES.get(method, method).format(backbone=backbone)
    return f"{base} + {PEFT_NAMES[peft]}" if peft else base


def _group(method: str) -> str:
    return ZERO if method == "zero-shot" else SUP if method == "supervised" else SEMI


def _keep(values: tuple[str, ...], chosen: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(v for v in values if v in chosen) if chosen else values


def _cells(opts: Options, suites, rows, *, column=lambda s, **kw: s, **fixed) -> list[CellSpec]:
    """Cells for rows (method, backbone, peft, label, extra) x suites x seeds, filtered by opts. A
    method in ``opts.methods`` that the rows lack (a plug-in's, or a built-in one the table leaves out)
    joins as SemiVLA does: a copy of each SemiVLA row, named after it."""
    out = []
    have = {r[0] for r in rows}
    template = [r for r in rows if r[0] == "semivla"]
    rows = list(rows) + [
        (m, backbone, peft, row.replace("SemiVLA", _name(m, backbone)), extra)
        for m in opts.methods
        if m not in have
        for _, backbone, peft, row, extra in template
    ]
    rows += _joined_backbones(opts, rows)
    for method, backbone, peft, row, extra in rows:
        if opts.methods and method not in opts.methods:
            continue
        if opts.rows and row not in opts.rows:
            continue
        if opts.backbones and backbone not in opts.backbones:
            continue
        for suite in suites:
            for seed in opts.seed_list() if method != "zero-shot" else range(1):
                kw = {**fixed, **extra}
                out.append(
                    CellSpec(
                        method,
                        backbone,
                        suite,
                        peft,
                        seed=seed,
                        row=row,
                        group=_group(method),
                        column=column(suite, **kw),
                        **kw,
                    )
                )
    return out


def _joined_backbones(opts: Options, rows: list) -> list:
    """A backbone in ``opts.backbones`` that the rows lack (a plug-in's, or a built-in one the table
    leaves out) joins as openvla does: a copy of each openvla row it can run (its PEFT strategy
    supported; an evaluation-only backbone only in zero-shot rows), named after it."""
    from harness.api.registry import BACKBONES

    have = {r[1] for r in rows}
    out = []
    for b in opts.backbones:
        if b in have or b not in BACKBONES:
            continue
        cls = BACKBONES.get(b).cls
        for method, backbone, peft, row, extra in rows:
            trains = method != "zero-shot"
            if (
                backbone != "openvla"
                or peft not in cls.supported_peft()
                or (trains and getattr(cls, "evaluation_only", False))
            ):
                continue
            label = row.replace("openvla", b) if "openvla" in row else f"{row} ({b})"  # rows stay unique
            out.append((method, b, peft, label, extra))
    return out


def _suites(opts: Options, default: tuple[str, ...]) -> tuple[str, ...]:
    return opts.suites or default


def _peft_rows(method: str, pefts: tuple[str, ...], backbone: str = "openvla") -> list[tuple]:
    return [(method, backbone, p, _name(method, backbone, p), {}) for p in pefts]


def _main(opts: Options) -> list[CellSpec]:
    rows = [("zero-shot", "openvla", "full", _name("zero-shot", "openvla"), {})]
    rows += _peft_rows("supervised", ("linear-probe", "adapter", "lora", "qlora", "full"))
    rows += _peft_rows("semivla", ("adapter", "lora", "qlora", "selective-lora", "full"))
    return _cells(opts, _suites(opts, LIBERO), rows)


def _cross(opts: Options) -> list[CellSpec]:
    rows = [("zero-shot", "openvla", "full", _name("zero-shot", "openvla"), {})]
    rows += _peft_rows("supervised", ("lora", "adapter", "qlora", "selective-lora"))
    rows += _peft_rows("semivla", ("lora", "adapter", "qlora", "selective-lora"))
    # The paper's cross-benchmark table: LIBERO, SIMPLER and CALVIN (here calvin-style, scored by average length).
    return _cells(opts, _suites(opts, LIBERO + SIMPLER + ("calvin-style",)), rows)


def _many_model(opts: Options) -> list[CellSpec]:
    rows = [("zero-shot", "openvla", "full", _name("zero-shot", "openvla"), {})]
    rows += [("supervised", b, "full", f"{b}-FT", {}) for b in BACKBONES_ALL]
    rows += [(m, "openvla", "full", _name(m, "openvla"), {}) for m in SSL_BASELINES]
    rows += [(m, "openvla", "full", f"{_name(m, 'openvla')} (v1)", {"sets": LAM_V1_SETS}) for m in LAM_METHODS]
    rows += [
        (m, "openvla", "full", f"{_name(m, 'openvla')} (standardised)", {"sets": LAM_STD_SETS}) for m in LAM_METHODS
    ]
    rows += [("state-pseudo", "openvla", "full", "State-Pseudo (v1: raw state)", {"sets": STATE_V1_SETS})]
    rows += [("state-pseudo", "openvla", "full", "State-Pseudo (v2: batch statistics)", {"sets": STATE_V2_SETS})]
    rows += [("semivla", b, "full", f"SemiVLA-{b}", {}) for b in BACKBONES_ALL]
    return _cells(opts, _suites(opts, LIBERO + SIMPLER), rows)


LAM_METHODS = ("lam-pseudo", "lara-align")


RATIOS = (0.01, 0.05, 0.1, 0.2, 1.0)


def _label_ratio(opts: Options) -> list[CellSpec]:
    rows = _peft_rows("supervised", ("lora", "adapter", "qlora"))
    rows += _peft_rows("semivla", ("lora", "adapter", "qlora", "selective-lora"))
    out = []
    for r in RATIOS:
        out += _cells(
            opts,
            _suites(opts, LIBERO),
            rows,
            label_ratio=r,
            column=lambda s, label_ratio, **kw: "Full" if label_ratio == 1.0 else f"{100 * label_ratio:g}%",
        )
    return out


SHOTS = (1, 5, 10, 20)


def _few_shot(opts: Options) -> list[CellSpec]:
    # More demonstrations than the largest shot count, so every regime has unlabelled data too.
    demos = (("data.demos_per_task", str(2 * max(SHOTS))),)
    zero = _cells(
        opts,
        _suites(opts, LIBERO),
        [("zero-shot", "openvla", "full", _name("zero-shot", "openvla"), {"sets": demos})],
        column=lambda s, **kw: "any",
    )
    rows = _peft_rows("supervised", ("lora", "adapter", "selective-lora"))
    rows += _peft_rows("semivla", ("lora", "adapter", "selective-lora"))
    out = zero
    for k in SHOTS:
        out += _cells(
            opts,
            _suites(opts, LIBERO),
            [(*r[:4], {"sets": demos}) for r in rows],
            shots=k,
            label_ratio=None,
            column=lambda s, shots, **kw: f"{shots}-shot",
        )
    return out


def _efficiency(opts: Options) -> list[CellSpec]:
    rows = _peft_rows("supervised", ("full", "adapter", "lora", "qlora", "selective-lora"))
    rows += _peft_rows("semivla", ("adapter", "lora", "qlora", "selective-lora"))
    return _cells(opts, _suites(opts, LIBERO), rows)


def _ablation_components(opts: Options) -> list[CellSpec]:
    def sv(label, **sets):
        return ("semivla", "openvla", "lora", label, {"sets": tuple((f"method.{k}", str(v)) for k, v in sets.items())})

    rows = [
        ("supervised", "openvla", "lora", "Supervised LoRA", {}),
        sv("Naive pseudo-action", reliability="", teacher_update="frozen"),
        sv("+ VLA reliability controller", reliability="vl,act,temp", teacher_update="frozen"),
        sv("+ Bottleneck-projected update", reliability="vl,act,temp", teacher_update="bpa", lambda_align=0.0),
        sv("SemiVLA Full"),
    ]
    return _cells(opts, _suites(opts, LIBERO), rows)


RELIABILITY_DESIGNS = (
    ("Confidence only", "confidence"),
    ("Vision-language only", "vl"),
    ("Action feasibility only", "act"),
    ("Temporal consistency only", "temp"),
    ("VL + Action", "vl,act"),
    ("VL + Action + Temporal", "vl,act,temp"),
)


def _ablation_reliability(opts: Options) -> list[CellSpec]:
    rows = [
        ("semivla", "openvla", "lora", label, {"sets": (("method.reliability", terms),)})
        for label, terms in RELIABILITY_DESIGNS
    ]
    return _cells(opts, _suites(opts, LIBERO), rows)


TEACHER_UPDATES = (
    ("Frozen teacher", "frozen"),
    ("Standard EMA", "ema"),
    ("Reliability-aware EMA", "reliability-ema"),
    ("Bottleneck-projected update", "bpa"),
)


def _ablation_teacher(opts: Options) -> list[CellSpec]:
    rows = [
        ("semivla", "openvla", "lora", label, {"sets": (("method.teacher_update", u),)}) for label, u in TEACHER_UPDATES
    ]
    return _cells(opts, _suites(opts, LIBERO), rows)


VARIANT_COLUMNS = (
    ("unseen-task", "Unseen Task"),
    ("lighting", "Lighting Var."),
    ("object", "Object Var."),
    ("distractor", "Distractor"),
)


def _robustness(opts: Options) -> list[CellSpec]:
    rows = [("zero-shot", "openvla", "full", _name("zero-shot", "openvla"), {})]
    rows += _peft_rows("supervised", ("lora", "adapter", "selective-lora"))
    rows += _peft_rows("semivla", ("lora", "adapter", "selective-lora"))
    out = []
    for variant, col in VARIANT_COLUMNS:
        out += _cells(opts, _suites(opts, LIBERO), rows, variant=variant, column=lambda s, col=col, **kw: col)
    return out


HEADROOM_SUITES = ("dmc-reacher", "dmc-point-mass", "libero-spatial", "simpler-pick")
HEADROOM_LOW_RATIO = 0.1


def shifts_of(suite: str) -> tuple[str, ...]:
    """The target shifts a suite defines (``suite.shift``; ``cold`` only for a suite without one)."""
    from harness.api.registry import SUITES

    return tuple(getattr(SUITES.get(suite).cls, "shifts", ("cold",)))


def shift_sets(shift: str) -> tuple[tuple[str, str], ...]:
    """The ``--set`` of a shift: none for ``cold``, so cold cells keep the keys they had before shifts."""
    return () if shift == "cold" else (("suite.shift", shift),)


def _headroom(opts: Options) -> list[CellSpec]:
    # Zero-shot, few labels, all labels: every cell adapts (or evaluates) the same pretrained checkpoint,
    # once per target shift the suite defines (cold, and warm where it has one).
    def rows(shift: str) -> list[tuple]:
        extra = {"sets": shift_sets(shift)}
        return [
            ("zero-shot", "openvla", "full", _name("zero-shot", "openvla"), extra),
            (
                "supervised",
                "openvla",
                "full",
                f"openvla, {100 * HEADROOM_LOW_RATIO:g}% labels",
                {"label_ratio": HEADROOM_LOW_RATIO, **extra},
            ),
            ("supervised", "openvla", "full", "openvla, all labels", {"label_ratio": 1.0, **extra}),
        ]

    # Suite by suite, so a sweep finishes one suite's verdict before it starts the next.
    return [
        c
        for suite in _suites(opts, HEADROOM_SUITES)
        for shift in shifts_of(suite)
        for c in _cells(opts, (suite,), rows(shift), column=lambda s, shift=shift, **kw: shift_column(s, shift))
    ]


def shift_column(suite: str, shift: str) -> str:
    """A table column of a suite under a shift: the suite's name for cold, ``suite (warm)`` otherwise."""
    return suite if shift == "cold" else f"{suite} ({shift})"


def _headroom_summary(runs: list) -> dict:
    from harness.experiments.headroom import summary

    return summary(runs)


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in [
        Preset("main", "Main results under limited action supervision (OpenVLA backbone, 10% labels)", "suite", _main),
        Preset(
            "cross-benchmark",
            "Cross-benchmark evaluation (OpenVLA, 10% labels)",
            "suite",
            _cross,
            LIBERO + SIMPLER + ("calvin-style",),
        ),
        Preset(
            "many-model",
            "Many-model comparison (10% labelled, 90% unlabelled trajectories)",
            "suite",
            _many_model,
            LIBERO + SIMPLER,
        ),
        Preset(
            "label-ratio", "Effect of the labelled trajectory ratio (average over suites)", "label_ratio", _label_ratio
        ),
        Preset("few-shot", "Few-shot adaptation (average over suites)", "shots", _few_shot),
        Preset(
            "efficiency", "Efficiency under limited action supervision (OpenVLA, 10% labels)", "efficiency", _efficiency
        ),
        Preset(
            "ablation-components",
            "Ablation of SemiVLA's components (OpenVLA + LoRA, 10% labels)",
            "avg",
            _ablation_components,
        ),
        Preset(
            "ablation-reliability",
            "Ablation of the reliability controller (SemiVLA + LoRA, OpenVLA)",
            "reliability",
            _ablation_reliability,
        ),
        Preset(
            "ablation-teacher", "Effect of the teacher update (SemiVLA + LoRA, OpenVLA)", "teacher", _ablation_teacher
        ),
        Preset(
            "robustness", "Generalisation and robustness under limited supervision (OpenVLA)", "variant", _robustness
        ),
        Preset(
            "headroom",
            "Headroom: zero-shot < few labels < all labels (supervised, one pretrained checkpoint)",
            "suite",
            _headroom,
            HEADROOM_SUITES,
            summary=_headroom_summary,
        ),
    ]
}


def preset_names() -> list[str]:
    """The built-in presets, then those plug-in packages registered (``harness.api.PRESETS``)."""
    from harness.api.registry import PRESETS as PLUGIN_PRESETS

    return [*PRESETS, *(n for n in PLUGIN_PRESETS.names() if n not in PRESETS)]


def _plugin_preset(name: str) -> Preset:
    """A plug-in's ``harness.api.Preset`` as a table of the sweep and the report (a column per suite)."""
    from harness.api.registry import PRESETS as PLUGIN_PRESETS

    table = PLUGIN_PRESETS.get(name).cls()

    def build(opts: Options) -> list[CellSpec]:
        rows = [
            (r.method, r.backbone, r.peft, r.label or _name(r.method, r.backbone), {"sets": r.sets} if r.sets else {})
            for r in table.rows()
        ]
        return _cells(opts, _suites(opts, tuple(table.default_suites)), rows)

    return Preset(name, table.caption or name, "suite", build, tuple(table.default_suites))


def get_preset(name: str) -> Preset:
    if name in PRESETS:
        return PRESETS[name]
    from harness.api.registry import PRESETS as PLUGIN_PRESETS

    if name in PLUGIN_PRESETS:
        return _plugin_preset(name)
    raise UsageError(f"unknown preset {name!r}; valid presets: {', '.join(preset_names())}")


def expand(name: str, opts: Options) -> list[CellSpec]:
    """The preset's cells, narrowed by ``opts``; a selection that leaves nothing is an error."""
    from harness.api.registry import BACKBONES, METHODS, SUITES, load_plugins

    load_plugins()  # idempotent: a script or test that expands a preset outside the CLI sees the same registry
    for kind, values, registry in (
        ("suite", opts.suites, SUITES),
        ("backbone", opts.backbones, BACKBONES),
        ("method", opts.methods, METHODS),
    ):
        for v in values:
            if v not in registry:
                raise UsageError(f"unknown {kind} {v!r}; valid: {', '.join(registry.names())}")
    if opts.seeds < 1:
        raise UsageError(f"--seeds {opts.seeds} must be >= 1")
    cells = get_preset(name).build(opts)
    if opts.methods:  # a registered method the preset has no row for is dropped silently otherwise
        placed = {c.method for c in get_preset(name).build(Options(opts.suites, opts.backbones, opts.methods, 1))}
        unplaced = [m for m in opts.methods if m not in placed]
        if unplaced:
            own = {c.method for c in get_preset(name).build(Options(opts.suites, opts.backbones, (), 1))}
            raise UsageError(
                f"preset {name} has no row for method {unplaced[0]!r} and no SemiVLA row it could join as; "
                f"its methods: {', '.join(sorted(own))}"
            )
    if opts.rows:
        known = {c.row for c in get_preset(name).build(Options(opts.suites, opts.backbones, (), 1))}
        unknown = [r for r in opts.rows if r not in known]
        if unknown:
            raise UsageError(f"unknown row {unknown[0]!r} in preset {name}; valid: {', '.join(sorted(known))}")
    if not cells:
        raise UsageError(
            f"preset {name} has no cells for this selection (methods {', '.join(opts.methods) or 'all'}, "
            f"backbones {', '.join(opts.backbones) or 'all'})"
        )
    return cells


__all__ = ["CellSpec", "Options", "PRESETS", "Preset", "expand", "get_preset", "preset_names"]


SEQUENTIAL_KEY = "eval.sequential_against"


def sequential_cells(cells: list[CellSpec], profile: str, extra: dict[str, str]) -> list[CellSpec]:
    """``--sequential``: every cell of a method other than supervised and zero-shot that has a
    supervised cell of the same seed, suite, backbone, PEFT and labels in ``cells`` is evaluated
    against it pair by pair (``eval.sequential_against`` = that cell's key) and stops once decided."""
    from dataclasses import replace

    keys = {c.resolve(profile, extra).config_hash() for c in cells}
    out = []
    for c in cells:
        if c.method in ("supervised", "zero-shot"):
            out.append(c)
            continue
        base = replace(c, method="supervised", sets=())
        key = base.resolve(profile, extra).config_hash()
        out.append(replace(c, sets=(*c.sets, (SEQUENTIAL_KEY, key))) if key in keys else c)
    return out
