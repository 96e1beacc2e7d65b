"""The sequential comparison (harness/evaluation/sequential.py) by simulation: its error rate when the
two policies are equal, and its power and episodes when they are not, against a fixed-N test.

- null: A and B share a success rate p in {0.2, 0.5, 0.8}; the share of comparisons that declare any
  ordering must stay at most alpha (plus Monte Carlo tolerance);
- alternatives: B above A by 10, 20 and 30 points (A at 0.4, 0.3 and 0.3); power (the share that
  says "B better"), mean pairs used, and the pairs a fixed-N z-test needs for the same power.

Pairs are independent draws here (STEP's model). Paired initial states make the two outcomes
positively correlated, which only shrinks the spread of their difference: ``--rho`` simulates that.

Run: .venv/bin/python benchmarks/bench_sequential.py [--sims 10000] [--plot docs/sequential.png]
"""

from __future__ import annotations

import argparse
import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np

NULLS = (0.2, 0.5, 0.8)
ALTERNATIVES = ((0.4, 0.5), (0.3, 0.5), (0.3, 0.6))  # +10, +20, +30 points


def draw_pairs(p_a: float, p_b: float, n: int, rng: np.random.Generator, rho: float = 0.0) -> np.ndarray:
    """(n, 2) booleans: A's and B's successes, correlated by ``rho`` through a shared initial-state
    difficulty (a Gaussian copula)."""
    from scipy.stats import norm

    z = rng.standard_normal((n, 2))
    if rho:
        z[:, 1] = rho * z[:, 0] + math.sqrt(1 - rho**2) * z[:, 1]
    return np.stack([z[:, 0] < norm.ppf(p_a), z[:, 1] < norm.ppf(p_b)], axis=1)


def _chunk(args: tuple) -> list[tuple[str, int]]:
    from harness.evaluation.sequential import PairedSequentialTest

    p_a, p_b, sims, alpha, n_max, seed, rho = args
    rng = np.random.default_rng(seed)
    test = PairedSequentialTest(alpha, n_max, seed=seed)
    out = []
    for _ in range(sims):
        test.reset()
        v = test.run(map(tuple, draw_pairs(p_a, p_b, n_max, rng, rho).tolist()))
        out.append((v.decision, v.pairs))
    return out


def simulate(
    p_a: float,
    p_b: float,
    sims: int,
    alpha: float = 0.05,
    n_max: int = 200,
    seed: int = 0,
    rho: float = 0.0,
    jobs: int = 2,
) -> dict[str, float]:
    """Decision shares and mean pairs over ``sims`` simulated comparisons (in ``jobs`` processes)."""
    from harness.evaluation.sequential import PairedSequentialTest

    PairedSequentialTest(alpha, n_max)  # its decision table exists (synthesised once) before the workers read it
    parts = [(p_a, p_b, sims // jobs + (i < sims % jobs), alpha, n_max, seed * 1000 + i, rho) for i in range(jobs)]
    if jobs == 1:
        results = _chunk(parts[0])
    else:
        with ProcessPoolExecutor(jobs) as pool:
            results = [r for part in pool.map(_chunk, parts) for r in part]
    decisions = [d for d, _ in results]
    return {
        "sims": len(results),
        "better": decisions.count("B better") / len(results),
        "worse": decisions.count("B worse") / len(results),
        "mean_pairs": float(np.mean([n for _, n in results])),
    }


def tolerance(alpha: float, sims: int) -> float:
    """Three binomial standard errors of a rejection rate of ``alpha`` over ``sims`` draws."""
    return 3 * math.sqrt(alpha * (1 - alpha) / sims)


def table(sims: int, alpha: float = 0.05, n_max: int = 200, rho: float = 0.0) -> list[dict]:
    from harness.evaluation.sequential import fixed_n

    rows = []
    for p in NULLS:
        r = simulate(p, p, sims, alpha, n_max, rho=rho)
        rows.append({"case": f"null p={p:g}", **r, "any_decision": r["better"] + r["worse"]})
    for p_a, p_b in ALTERNATIVES:
        r = simulate(p_a, p_b, sims, alpha, n_max, rho=rho)
        power = r["better"]
        # a power of 1.0 over the draws: the fixed-N test at 0.999 (its formula has no N for 1)
        n_fixed = fixed_n(p_a, p_b, alpha, min(max(power, 0.5), 0.999))
        rows.append(
            {"case": f"{p_a:g} vs {p_b:g} (+{round(100 * (p_b - p_a))})", **r, "power": power, "fixed_n": n_fixed}
        )
    return rows


def plot(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    alts = [r for r in rows if "power" in r]
    labels = [r["case"] for r in alts]
    x = np.arange(len(alts))
    fig, ax = plt.subplots(figsize=(5.2, 3.4))
    ax.bar(x - 0.2, [r["mean_pairs"] for r in alts], 0.4, label="sequential (STEP), mean pairs used")
    ax.bar(x + 0.2, [r["fixed_n"] for r in alts], 0.4, label="fixed-N z-test, same power")
    for i, r in enumerate(alts):
        ax.text(i, max(r["mean_pairs"], r["fixed_n"]) + 3, f"power {r['power']:.2f}", ha="center", fontsize=7)
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylabel("episodes per policy")
    ax.set_title("Episodes to a decision at alpha = 0.05 (cap 200)", fontsize=9)
    ax.set_ylim(0, 260)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--sims", type=int, default=10000)
    ap.add_argument("--alpha", type=float, default=0.05)
    ap.add_argument("--n-max", type=int, default=200)
    ap.add_argument("--rho", type=float, default=0.0)
    ap.add_argument("--plot")
    args = ap.parse_args()
    rows = table(args.sims, args.alpha, args.n_max, args.rho)
    tol = tolerance(args.alpha, args.sims)
    print("| case | sims | any ordering declared | B better | mean pairs | fixed-N pairs, same power |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        if "power" in r:
            print(f"| {r['case']} | {r['sims']} | - | {r['power']:.3f} | {r['mean_pairs']:.1f} | {r['fixed_n']} |")
        else:
            print(
                f"| {r['case']} | {r['sims']} | {r['any_decision']:.4f} (<= {args.alpha + tol:.4f}) | - | {r['mean_pairs']:.1f} | - |"
            )
    if args.plot:
        plot(rows, args.plot)
