"""A tiny run of every benchmark, so none of them rots (the figures themselves are not checked:
speed targets live in the benchmarks' own output, not in timed tests)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


def test_bench_methods_times_a_step_and_a_whole_schedule():
    import bench_methods

    names = ["supervised", "semivla"]
    step = bench_methods.step_times(names, "openvla", steps=2, size=32)
    cell = bench_methods.cell_times(names, "openvla", steps=4, size=32, repeats=1)
    assert set(step) == set(cell) == set(names) and all(v > 0 for v in (*step.values(), *cell.values()))


def test_bench_methods_times_semivla_at_a_cells_acceptance_unless_told_to_accept_all():
    import bench_methods
    import torch

    bench_methods.DEVICE = torch.device("cpu")
    lab, unl = bench_methods._batches(32)
    shares = {}
    for accept_all in (False, True):
        method = bench_methods.make("semivla", "openvla", 10, 32, last_stage=True, accept_all=accept_all)
        method.train_step(lab[0], unl[0], 0)
        shares[accept_all] = method.train_step(lab[1], unl[1], 1)["pseudo/train_accept_ratio"]
    assert shares == {False: 12 / 32, True: 1.0}  # the default accept_target, 36.8% of a batch of 32


def test_bench_backbones_measures_latency_and_overhead():
    import bench_backbones

    m, b = bench_backbones.model("openvla")
    assert bench_backbones.latency(m, b, calls=1) > 0
    bare, ours = bench_backbones.overhead(m, b, 2, repeats=1)
    assert bare > 0 and ours > 0


@pytest.mark.slow  # two torch processes: about 13 s
def test_bench_kernels_times_both_kernel_settings_in_their_own_processes():
    import bench_kernels

    native, portable = (bench_kernels.measure("openvla", k, steps=1) for k in ("native", "portable"))
    assert portable["capability"] == "DEFAULT" and native["step_s"] > 0 and portable["step_s"] > 0


def test_bench_eval_renders_and_predicts():
    import bench_eval

    assert bench_eval.steps_per_second(True, image_size=32, steps=3) > 0
    assert bench_eval.predictions_per_second(2, calls=1) > 0


def test_bench_suites_steps_a_dm_control_suite():
    import bench_suites

    from harness.api.registry import SUITES, load_plugins

    load_plugins()
    suite = SUITES.get("dmc-point-mass").cls()
    assert bench_suites.bare_steps_per_cpu_s(suite, 3) > 0
    assert bench_suites.eval_steps_per_cpu_s(suite, 3) > 0


@pytest.mark.parametrize("name", ["dmc-point-mass"])
def test_expert_success_rolls_the_expert(name):
    import expert_success

    from harness.api.registry import SUITES, load_plugins

    load_plugins()
    per_task = expert_success.rates(SUITES.get(name).cls(), 1, workers=0)
    assert per_task and all(tries >= ok >= 0 for ok, tries, _ in per_task.values())


def test_bench_concurrency_runs_jobs_side_by_side():
    import bench_concurrency

    rates = bench_concurrency.run_jobs("PASSIVE", 2, seconds=0.5, threads=1)
    assert len(rates) == 2 and all(r > 0 for r in rates)


@pytest.mark.slow
def test_bench_remote_rolls_out_in_process_and_over_the_wire():
    import bench_remote

    from harness.api.registry import load_plugins

    load_plugins()
    rates = bench_remote.measure(episodes=2, max_steps=3, repeats=1, profile="smoke")
    assert set(rates) == {"in-process", "remote, batched", "remote, per env"} and all(r > 0 for r in rates.values())


def test_bench_roofline_counts_flops_and_times_every_pass():
    import bench_roofline

    from harness.api.registry import load_plugins

    load_plugins()
    peak, rows = bench_roofline.main(steps=1, only=["openvla"], threads=1)
    assert peak["gemm"] > 0 and peak["conv"] > 0
    by = {r["pass"]: r for r in rows}
    assert by["openvla train step"]["gflop"] > by["openvla eval step (batch 10)"]["gflop"] > 0
    assert by["SemiVLA step (36.8% accepted)"]["gflop"] > by["supervised step (same batches)"]["gflop"]
    assert all(r["ms"] > 0 and 0 < r["of_bound"] for r in rows)
    assert "openvla train step" in bench_roofline.table(rows)


def test_bench_backbones_times_each_speed_lever():
    import bench_backbones

    from harness.api.registry import load_plugins

    load_plugins()
    levers = ("loop", "auto", "fused", "channels_last", "bf16")
    t = bench_backbones.lever_times("openvla", steps=1, repeats=1, levers=levers)
    assert set(t) == set(levers) and all(v > 0 for v in t.values())
    assert all(v > 0 for v in bench_backbones.predict_times("openvla", calls=1, repeats=1).values())
