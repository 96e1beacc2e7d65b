"""What exposes a latent action model that carries nothing: codebook use, the latent probe against
the state probe, the collapse flag; the action decoder's inputs; and the state-pseudo reference row,
which never sees a hidden action."""

import numpy as np
import pytest
import torch
from test_backbone import SPEC, _batch
from test_methods import _student

from harness.api.errors import UsageError
from harness.api.method import OptimConfig
from harness.data.demos import Trajectory
from harness.data.protocol import UnlabeledDataset, split
from harness.experiments.cell import PseudoDiagnostics
from harness.training.diagnostics import codebook_collapsed, latent_metrics, probe_error
from methods.dynamics import LatentActionModel
from methods.idm import StatePseudo, StatePseudoConfig
from methods.latent import LAMPseudo, LAMPseudoConfig


def _trajs(n=12, length=20, seed=0):
    """Trajectories whose action is a function of the proprio state (a_t = tanh(s_t[:3]))."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        state = rng.normal(size=(length, 4)).astype(np.float32)
        actions = np.tanh(state[:, :3]) * np.array([1.0, 2.0, 2.5]) + np.array([0.0, 0.0, 2.5])
        images = {"fixed": rng.integers(0, 255, (length, 32, 32, 3), dtype=np.uint8)}
        out.append(Trajectory("t0", SPEC.instructions[i % 2], images, state, actions.astype(np.float32), i, i))
    return out


def test_probe_reads_an_informative_latent_and_not_a_constant_one():
    g = torch.Generator().manual_seed(0)
    y = torch.rand(400, 2, generator=g) * 2 - 1
    informative = torch.cat([y, torch.randn(400, 3, generator=g) * 0.01], -1)
    constant = torch.zeros(400, 5)
    fit, test = slice(0, 200), slice(200, 400)
    good = probe_error(informative[fit], y[fit], informative[test], y[test], seed=0)
    none = probe_error(constant[fit], y[fit], constant[test], y[test], seed=0)
    baseline = float((y[test] - y[fit].mean(0)).abs().mean())
    assert good < 0.15 and none == pytest.approx(baseline, abs=0.05), (good, none, baseline)
    # the probe leaves the training's random stream alone
    torch.manual_seed(3)
    before = torch.rand(1)
    torch.manual_seed(3)
    probe_error(informative[fit], y[fit], informative[test], y[test], seed=0)
    assert torch.equal(torch.rand(1), before)


def test_one_code_is_counted_and_flagged_collapsed():
    idx = torch.zeros(64, dtype=torch.long)
    state, truth = torch.randn(64, 4), torch.rand(64, 3) * 2 - 1
    m = latent_metrics(torch.ones(64, 8), idx, 16, state, truth, np.repeat(np.arange(8), 8), seed=0)
    assert m["lam/codes_used"] == 1.0 and m["lam/perplexity"] == pytest.approx(1.0)
    assert m["lam/latent_probe_error"] == pytest.approx(m["lam/constant_probe_error"], abs=0.05)
    assert codebook_collapsed([(100, 1.0), (200, 1.0), (300, 1.0)], warmup_step=100) is True
    assert (
        codebook_collapsed([(50, 4.0), (100, 1.0), (300, 1.0)], warmup_step=100) is True
    )  # before warm-up: not judged
    assert codebook_collapsed([(100, 1.0), (200, 3.0)], warmup_step=100) is False
    assert codebook_collapsed([(50, 1.0)], warmup_step=100) is None


def _lam_method(**kw):
    return LAMPseudo(_student(), LAMPseudoConfig(recon_size=16, **kw), OptimConfig(lr=1e-3, total_steps=10))


def test_a_constant_latent_lam_is_flagged_by_the_diagnostics():
    """A LAM whose encoder gives every frame pair the same code: one code in use, the latent probe no
    better than the mean action, and the collapse rule says so."""
    parts = split(_trajs(), seed=0, label_ratio=0.25)
    unl = UnlabeledDataset(parts.unlabeled, SPEC.instructions, ("fixed",))
    method = _lam_method()
    method.lam.encoder.head[-1].weight.data.zero_()  # a constant pre-quantisation latent: one code
    for p in method.lam.encoder.parameters():
        p.requires_grad_(False)
    diag = PseudoDiagnostics(unl, parts.hidden, method.student.normalizer, seed=0)
    out = diag(method)
    assert out["lam/codes_used"] == 1.0
    assert out["lam/latent_probe_error"] >= out["lam/constant_probe_error"] - 0.05
    assert out["lam/state_probe_error"] < out["lam/constant_probe_error"]  # the state does carry the action here
    assert codebook_collapsed([(5, out["lam/codes_used"]), (10, out["lam/codes_used"])], method.warmup_steps)


def test_decoder_inputs_latent_ignores_the_state_and_latent_plus_state_reads_it():
    q, s1, s2 = torch.randn(4, 8), torch.randn(4, 2), torch.randn(4, 2)
    alone = LatentActionModel(1, 2, 2, codes=8, dim=8, decoder_inputs="latent")
    assert torch.equal(alone.decode_action(q, s1), alone.decode_action(q, s2))
    both = LatentActionModel(1, 2, 2, codes=8, dim=8, decoder_inputs="latent+state")
    assert not torch.equal(both.decode_action(q, s1), both.decode_action(q, s2))
    assert LAMPseudoConfig().decoder_inputs == "latent" and LAMPseudoConfig().objective == "dynamics"
    with pytest.raises(ValueError, match="valid: latent, latent\\+state"):
        LatentActionModel(1, 2, 2, decoder_inputs="state")


def test_change_objective_scores_a_still_prediction_one_and_frame_objective_near_zero():
    """Copying o_t is a perfect score under the plain frame MSE when little moves: the collapse."""
    g = torch.Generator().manual_seed(0)
    now = torch.randint(0, 255, (8, 1, 16, 16, 3), dtype=torch.uint8, generator=g)
    nxt = now.clone()
    nxt[:, :, 4:6, 4:6] = 255 - nxt[:, :, 4:6, 4:6]  # a few pixels move
    batch = {"images": now, "next_images": nxt}
    batch["state"], batch["next_state"] = torch.zeros(8, 2), torch.randn(8, 2, generator=g)
    for objective, expect in (("dynamics", 1.0), ("change", 1.0), ("frame", 0.0)):
        lam = LatentActionModel(1, 2, 2, codes=8, dim=8, size=16, objective=objective)
        decoders = [lam.decoder, getattr(lam, "state_decoder", torch.nn.Identity())]
        for p in (p for d in decoders for p in d.parameters()):
            torch.nn.init.zeros_(p)  # predicts "nothing moves"
        loss = float(lam.reconstruction_loss(batch, torch.zeros(8, 8)).detach())
        assert loss == pytest.approx(expect, abs=0.02), objective


class _NoActions(dict):
    """An unlabelled batch that fails the test when anything reads an action from it."""

    def __getitem__(self, key):
        assert key not in ("actions", "action_mask"), f"read {key} of an unlabelled batch"
        return super().__getitem__(key)

    def get(self, key, default=None):
        assert key not in ("actions", "action_mask"), f"read {key} of an unlabelled batch"
        return super().get(key, default)


@pytest.mark.slow  # trains a method on smoke demos: about 13 s
def test_state_pseudo_never_reads_an_unlabelled_action_and_learns_from_the_state():
    parts = split(_trajs(), seed=0, label_ratio=0.5)
    from harness.data.protocol import LabeledDataset

    lab = LabeledDataset(parts.labeled, SPEC.instructions, ("fixed",))
    unl = UnlabeledDataset(parts.unlabeled, SPEC.instructions, ("fixed",))
    assert not hasattr(unl, "actions")
    student = _student()
    student.set_action_stats(np.concatenate([t.actions for t in parts.labeled]))
    method = StatePseudo(student, StatePseudoConfig(warmup_fraction=0.5), OptimConfig(lr=1e-3, total_steps=300))
    rng = np.random.default_rng(0)
    for step in range(300):
        lb = lab.batch(rng.integers(0, len(lab), 32))
        ub = _NoActions(unl.batch(rng.integers(0, len(unl), 32)))
        method.train_step(lb, ub if step % 50 == 0 else None, step)
    diag = PseudoDiagnostics(unl, parts.hidden, student.normalizer, seed=0)
    out = diag(method)
    const = diag(_ConstantLabels(method))
    assert out["pseudo/action_error"] < 0.6 * const["pseudo/action_error"], (out, const)
    # the pseudo-actions come from the state alone: other images, the same labels
    b = unl.batch(np.arange(16))
    other = dict(b, images=torch.zeros_like(b["images"]), next_images=torch.zeros_like(b["next_images"]))
    assert torch.equal(method.pseudo_actions(_NoActions(b)).actions, method.pseudo_actions(_NoActions(other)).actions)
    assert StatePseudoConfig().inputs == "state"


class _ConstantLabels:
    """A method whose pseudo-action is the labelled mean (the error to beat)."""

    def __init__(self, method):
        self.student = method.student

    def policy(self):
        return self.student

    def pseudo_actions(self, unlabeled):
        from harness.api.method import PseudoLabels

        n = unlabeled["state"].shape[0]
        mean = self.student.normalizer.unnormalize(torch.zeros(1, 3)).expand(n, 3)
        return PseudoLabels(mean, torch.ones(n, dtype=torch.bool))

    def latent_codes(self, unlabeled):
        return None


def test_lam_pseudo_trains_on_batches_without_actions():
    method = _lam_method()
    unl = {k: v for k, v in _batch(seed=5).items() if k not in ("actions", "action_mask")}
    for step in range(4):
        out = method.train_step(_batch(), _NoActions(unl), step)
    assert "lam/batch_codes_used" in out and method.latent_codes(unl).index.shape == (8,)


def test_the_report_marks_a_row_whose_codebook_collapsed():
    from harness.experiments.presets import CellSpec
    from harness.results.report import CellRun
    from harness.results.report.render import table_lines
    from harness.results.report.tables import build_table, collapsed

    eps = [{"task": "a", "init_index": i, "seed": 0, "success": 1.0} for i in range(4)]

    def run(row, tags, metrics):
        spec = CellSpec("lam-pseudo", "openvla", "dmc-reacher", row=row, group="semi-supervised", column="dmc-reacher")
        return CellRun(spec, row, "h", metrics, {}, tags, eps)

    runs = [
        run("LAM-Pseudo", {"diagnostics.collapsed": "false"}, {"lam/codes_used": 9.0}),
        run("LAM-Pseudo (v1)", {}, {"lam/codes_used": 1.0}),  # before the tag: its last batch count
        run("LARA", {"diagnostics.collapsed": "true"}, {"lam/codes_used": 1.0, "lam/batch_codes_used": 1.0}),
    ]
    assert [collapsed(r) for r in runs] == [False, True, True]
    labels = [line[0] for line in table_lines(build_table(runs), runs, "suite").rows]
    assert labels == ["LAM-Pseudo", "LAM-Pseudo (v1) (collapsed codebook)", "LARA (collapsed codebook)"]


def test_the_first_latent_models_keep_the_keys_of_their_carried_runs():
    """The many-model table keeps the collapsed v1 rows: their cells resolve to the keys of the runs
    in docs/runs (so the report finds them), and the fixed models are new cells."""
    import gzip
    import json

    from conftest import REPO

    from harness.experiments.presets import Options, expand

    carried = {}
    with gzip.open(REPO / "docs/runs/headroom-store.jsonl.gz", "rt") as f:
        for line in f:
            tags = json.loads(line)["tags"]
            carried[tags["config_hash"]] = tags["method"]
    opts = Options(("dmc-reacher",), ("openvla",), (), 3, ("LAM-Pseudo (v1)", "LARA-style Align (v1)", "LAM-Pseudo"))
    cells = expand("many-model", opts)
    keys = {c: c.resolve("default").config_hash() for c in cells}
    v1 = {key for c, key in keys.items() if c.row.endswith("(v1)")}
    assert v1 and len(v1) < len(keys)
    for c, key in keys.items():
        if c.row.endswith("(v1)"):
            assert carried.get(key) == c.method, c.row
        else:
            # The fixed model may have carried runs of its own (the study logs them), but never a v1 key.
            assert key not in v1, c.row


class _StudentsOwnLabels:
    """A method whose pseudo-actions are its student's own actions (a teacher copied from it)."""

    def __init__(self, student, shift=0.0):
        self.student, self.shift = student, shift

    def policy(self):
        return self.student

    def pseudo_actions(self, unlabeled):
        from harness.api.method import PseudoLabels

        with torch.no_grad():
            actions = self.student.predict(unlabeled, with_confidence=False).actions[:, 0] + self.shift
        return PseudoLabels(actions, torch.ones(actions.shape[0], dtype=torch.bool))

    def latent_codes(self, unlabeled):
        return None


def test_labels_copied_from_the_student_gain_nothing_over_it_and_the_diagnosis_changes_nothing():
    """The gain over the student is what a pseudo-label can teach: zero for the student's own
    actions, negative for worse ones; asking the student for its actions leaves the run alone."""
    parts = split(_trajs(), seed=0, label_ratio=0.25)
    unl = UnlabeledDataset(parts.unlabeled, SPEC.instructions, ("fixed",))
    student = _student()
    student.train()
    diag = PseudoDiagnostics(unl, parts.hidden, student.normalizer, seed=0)
    params = [p.detach().clone() for p in student.parameters()]
    torch.manual_seed(7)
    rng = torch.get_rng_state()
    own = diag(_StudentsOwnLabels(student))
    assert torch.equal(torch.get_rng_state(), rng) and student.training
    assert all(torch.equal(a, b) for a, b in zip(params, student.parameters()))
    assert own["pseudo/gain_over_student"] == pytest.approx(0.0, abs=1e-6)
    assert own["pseudo/better_than_student"] == 0.0 and own["pseudo/error_corr_student"] == pytest.approx(1.0)
    assert own["pseudo/student_error"] == pytest.approx(own["pseudo/action_error"], abs=1e-6)
    worse = diag(_StudentsOwnLabels(student, shift=5.0))  # far off in every dimension
    assert worse["pseudo/gain_over_student"] < 0 and worse["pseudo/gain_accepted"] < 0
    assert worse["pseudo/student_error"] == pytest.approx(own["pseudo/student_error"])


def test_gain_over_student_on_hand_made_errors():
    from harness.experiments.cell import against_student

    label = torch.tensor([0.1, 0.2, 0.3, 0.4])
    student = torch.tensor([0.3, 0.1, 0.5, 0.4])
    out = against_student(label, student, torch.tensor([True, True, False, False]))
    assert out["pseudo/student_error"] == pytest.approx(0.325)
    assert out["pseudo/gain_over_student"] == pytest.approx(0.075)
    assert out["pseudo/gain_accepted"] == pytest.approx(0.05)  # (0.2 - 0.1) / 2
    assert out["pseudo/better_than_student"] == 0.5  # frames 0 and 2; frame 3 ties
    assert np.isnan(
        against_student(label, torch.full((4,), 0.2), torch.ones(4, dtype=torch.bool))["pseudo/error_corr_student"]
    )


def test_start_gains_are_the_first_logged_diagnosis_also_after_a_resume(tmp_path):
    """The report's gain columns read the first diagnosis with pseudo-actions: by the end the
    student has fitted the labels. A resumed run continues its history, so its start stays."""
    from harness.experiments.cell import _start_gains
    from harness.tracking.store import Tracker

    tracker = Tracker(tmp_path)
    run_id = tracker.start({"method": "x"}, run_name="x")
    tracker.log_metrics({"pseudo/gain_over_student": 0.05, "pseudo/gain_accepted": 0.08}, step=500)
    tracker.flush()  # the checkpoint after a diagnosis flushes what was logged
    tracker.end("KILLED")  # interrupted; a resumed attempt logs on into the same run
    tracker.start({"method": "x"}, run_name="x", resume_id=run_id)
    tracker.log_metrics({"pseudo/gain_over_student": 0.01, "pseudo/gain_accepted": 0.0}, step=750)
    final = {"pseudo/gain_over_student": 0.0, "pseudo/gain_accepted": -0.01}
    assert _start_gains(tracker, final) == {"pseudo/start_gain_over_student": 0.05, "pseudo/start_gain_accepted": 0.08}
    assert _start_gains(tracker, {"pseudo/action_error": 0.1}) == {}  # no pseudo-actions: nothing to say
    tracker.end("FINISHED")


def _fit_regressor(standardize: bool, scale: float, steps: int = 225, stats: str = "running") -> float:
    """Held-out error of State-Pseudo's regressor fitted as the method fits it (batches of 32, its
    AdamW at 1e-3) on proprio states of the given scale; in normalised action units."""
    from methods.idm import StateRegressor

    g = torch.Generator().manual_seed(0)
    state = torch.randn(4000, 6, generator=g)
    target = torch.tanh(state[:, :3] * 2)  # the action is a function of the state
    torch.manual_seed(0)
    reg = StateRegressor(6, 3, 128, with_next=False, standardize=standardize, standardize_stats=stats)
    opt = torch.optim.AdamW(reg.parameters(), 1e-3, weight_decay=1e-4)
    for _ in range(steps):
        i = torch.randint(0, 3000, (32,), generator=g)
        loss = (reg({"state": state[i] * scale}) - target[i]).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    reg.eval()  # labelling: the fitted frames' running statistics
    with torch.no_grad():
        return float((reg({"state": state[3000:] * scale}) - target[3000:]).abs().mean())


def test_state_pseudo_standardises_small_proprio_states():
    """LIBERO's proprio dims have standard deviations of 0.004-0.1: raw, a warm cell's 225 warm-up
    steps fit them to little better than the mean action; standardised, as well as unit states."""
    unit = _fit_regressor(True, 1.0)
    small_raw, small_std = _fit_regressor(False, 0.01), _fit_regressor(True, 0.01)
    mean_action = float(torch.tanh(torch.randn(4000, 3) * 2).abs().mean())  # about the mean action's error
    assert small_std < 0.5 * small_raw and small_std == pytest.approx(unit, abs=0.02), (small_std, small_raw, unit)
    assert small_raw > 0.6 * mean_action
    from methods.idm import StatePseudoConfig

    assert StatePseudoConfig().standardize


def test_running_statistics_scale_every_batch_alike_and_fit_better_than_batch_statistics():
    from methods.dynamics import RunningStandardize

    norm = RunningStandardize(2)
    g = torch.Generator().manual_seed(0)
    data = torch.randn(6400, 2, generator=g) * torch.tensor([0.01, 3.0]) + torch.tensor([5.0, -1.0])
    for batch in data.split(32):
        norm(batch)
    norm.eval()
    out = norm(data)
    assert out.mean(0).abs().max() < 0.05 and (out.std(0) - 1).abs().max() < 0.05
    assert torch.equal(norm(data[:1]), out[:1])  # a frame's scale does not depend on its batch
    running, batch = _fit_regressor(True, 0.01, stats="running"), _fit_regressor(True, 0.01, stats="batch")
    assert running < batch, (running, batch)


def test_standardize_stats_must_be_known():
    from harness.config import resolve

    with pytest.raises(UsageError, match="unknown method.standardize_stats 'median'; valid: running, batch"):
        resolve(overrides={"method.name": "state-pseudo", "method.standardize_stats": "median"})
    with pytest.raises(UsageError, match="valid: running, batch"):
        resolve(overrides={"method.name": "lam-pseudo", "method.standardize_stats": "median"})


def test_the_batch_statistics_state_pseudo_keeps_its_key_and_the_running_one_is_a_new_cell():
    from harness.config import resolve
    from harness.experiments.presets import Options, expand

    v2 = resolve(overrides={"method.name": "state-pseudo", "method.standardize_stats": "batch"})
    new = resolve(overrides={"method.name": "state-pseudo"})
    assert "method.standardize_stats" not in v2._result_flat() and new.config_hash() != v2.config_hash()
    rows = {c.row: c for c in expand("many-model", Options(("dmc-reacher",), ("openvla",), (), 1))}
    v2_row, row = (
        rows["State-Pseudo (v2: batch statistics)"].resolve("default"),
        rows["State-Pseudo"].resolve("default"),
    )
    assert "method.standardize_stats" not in v2_row._result_flat() and v2_row.config_hash() != row.config_hash()


def test_the_first_state_pseudo_keeps_its_key_and_the_standardised_one_is_a_new_cell():
    from harness.config import resolve
    from harness.experiments.presets import Options, expand

    old = resolve(overrides={"method.name": "state-pseudo", "method.standardize": "false"})
    new = resolve(overrides={"method.name": "state-pseudo"})
    assert "method.standardize" not in old._result_flat() and new.config_hash() != old.config_hash()
    rows = {c.row: c for c in expand("many-model", Options(("dmc-reacher",), ("openvla",), (), 1))}
    assert (
        rows["State-Pseudo (v1: raw state)"].resolve("default").config_hash()
        != rows["State-Pseudo"].resolve("default").config_hash()
    )


class _NoPseudoActions(_StudentsOwnLabels):
    def pseudo_actions(self, unlabeled):
        return None


def test_a_method_without_pseudo_actions_logs_its_policys_own_error():
    parts = split(_trajs(), seed=0, label_ratio=0.25)
    unl = UnlabeledDataset(parts.unlabeled, SPEC.instructions, ("fixed",))
    student = _student()
    diag = PseudoDiagnostics(unl, parts.hidden, student.normalizer, seed=0)
    out = diag(_NoPseudoActions(student))
    assert set(out) == {"pseudo/student_error"}
    assert out["pseudo/student_error"] == pytest.approx(diag(_StudentsOwnLabels(student))["pseudo/student_error"])


def _lam_codes_used(standardize: bool, steps: int = 100) -> int:
    """Codes a latent action model uses on held-out pairs after ``steps`` of training, where only the
    proprio change says what the action was (the frames never change) and the states are on
    LIBERO's scale (standard deviation 0.01, one step's change about a tenth of that)."""
    import torch.nn.functional as F

    g = torch.Generator().manual_seed(0)
    s = torch.randn(4000, 6, generator=g) * 0.01
    a = torch.tanh(torch.randn(4000, 3, generator=g))
    s_next = s + 0.001 * (a @ torch.randn(3, 6, generator=g))
    img = torch.randint(0, 255, (1, 1, 16, 16, 3), dtype=torch.uint8, generator=g).expand(4000, -1, -1, -1, -1)
    torch.manual_seed(0)
    lam = LatentActionModel(1, 6, 3, codes=64, dim=16, size=16, standardize=standardize)
    opt = torch.optim.AdamW(lam.parameters(), 1e-3, weight_decay=1e-4)
    for step in range(steps):
        i = torch.randint(0, 3000, (64,), generator=g)
        batch = {"images": img[i], "next_images": img[i], "state": s[i], "next_state": s_next[i]}
        lam.train()
        z, q, _, vq = lam.encode(batch)
        act = F.l1_loss(lam.decode_action(q[:16].detach(), batch["state"][:16]), a[i][:16])
        loss = lam.reconstruction_loss(batch, q) + vq + act
        opt.zero_grad()
        loss.backward()
        opt.step()
        if (step + 1) % 50 == 0:
            lam.vq.restart_dead(z.detach(), g)
    lam.eval()  # encoding: the fitted batches' running statistics
    with torch.no_grad():
        held = {"images": img[3000:], "next_images": img[3000:], "state": s[3000:], "next_state": s_next[3000:]}
        return int(lam.encode(held)[2].unique().numel())


@pytest.mark.slow  # trains two latent action models: about 20 s
def test_latent_action_model_standardises_small_proprio_states():
    """Raw, a proprio change a thousandth of the unit scale reaches the encoder as nothing and the
    codebook stays at one code (measured: 1); standardised, it is in use (measured: 30 of 64)."""
    from methods.latent import LatentConfig

    assert _lam_codes_used(False) <= 2 and _lam_codes_used(True) >= 8
    assert not LatentConfig().standardize  # raw suits dm-control's unit-scale states (LatentConfig)


def test_the_latent_action_models_keep_their_keys_and_the_standardised_ones_are_new_cells():
    from harness.config import resolve
    from harness.experiments.presets import Options, expand

    for method in ("lam-pseudo", "lara-align"):
        old = resolve(overrides={"method.name": method})
        new = resolve(overrides={"method.name": method, "method.standardize": "true"})
        assert "method.standardize" not in old._result_flat() and new.config_hash() != old.config_hash()
    rows = {c.row: c for c in expand("many-model", Options(("dmc-reacher",), ("openvla",), (), 1))}
    for name in ("LAM-Pseudo", "LARA-style Align"):
        std = rows[f"{name} (standardised)"].resolve("default")
        assert std.method_cfg.standardize and std.config_hash() != rows[name].resolve("default").config_hash()


def test_how_inputs_are_standardised_is_out_of_the_key_while_they_are_not():
    from harness.config import resolve

    for method in ("state-pseudo", "lam-pseudo"):
        off = {"method.name": method, "method.standardize": "false"}
        assert (
            resolve(overrides={**off, "method.standardize_stats": "running"}).config_hash()
            == resolve(overrides={**off, "method.standardize_stats": "batch"}).config_hash()
        )
        on = {"method.name": method, "method.standardize": "true"}
        assert (
            resolve(overrides={**on, "method.standardize_stats": "running"}).config_hash()
            != resolve(overrides={**on, "method.standardize_stats": "batch"}).config_hash()
        )
