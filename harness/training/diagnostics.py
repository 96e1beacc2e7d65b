"""Diagnostics of latent action models against the hidden actions (the harness's side only).

What a latent action method wins with must be visible: a codebook that collapsed to one code
carries nothing, and a decoder that reads the proprio state then is a state regressor. At every
checkpoint the harness measures, on a fixed set of unlabelled frames:

- ``lam/codes_used`` and ``lam/perplexity`` of the codes those frames get;
- ``lam/latent_probe_error``: the held-out error of a small regressor from the latent to the hidden
  true action, next to ``lam/state_probe_error`` (the same regressor from the proprio state alone)
  and ``lam/constant_probe_error`` (the mean action). Fitted on half of the trajectories, scored
  on the others, in the normalised [-1, 1] units of ``pseudo/action_error``.

The hidden actions never reach the method: it only returns its latents.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

PROBE_STEPS = 300
PROBE_HIDDEN = 64


def probe_error(
    x_fit: torch.Tensor, y_fit: torch.Tensor, x_test: torch.Tensor, y_test: torch.Tensor, seed: int
) -> float:
    """Mean L1 error on the test frames of a small MLP fitted on the fit frames (full batch, Adam).

    Inputs are standardised with the fit frames' statistics. It runs on a forked RNG, so a
    diagnosis leaves the training's random stream as it was."""
    mean, std = x_fit.mean(0), x_fit.std(0).clamp(min=1e-6)
    with torch.random.fork_rng(devices=[]), torch.enable_grad():
        torch.manual_seed(seed)
        net = nn.Sequential(nn.Linear(x_fit.shape[1], PROBE_HIDDEN), nn.GELU(), nn.Linear(PROBE_HIDDEN, y_fit.shape[1]))
        opt = torch.optim.Adam(net.parameters(), lr=1e-2)
        xf = (x_fit - mean) / std
        for _ in range(PROBE_STEPS):
            loss = (net(xf) - y_fit).abs().mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        with torch.no_grad():
            return float((net((x_test - mean) / std) - y_test).abs().mean())


def halves(traj_index: np.ndarray, seed: int) -> np.ndarray:
    """True for the frames of a seeded half of the trajectories (the probes' fit set)."""
    trajs = np.unique(traj_index)
    rng = np.random.default_rng(seed + 77)
    fit = set(rng.permutation(trajs)[: max(1, len(trajs) // 2)].tolist())
    return np.array([t in fit for t in traj_index])


def latent_metrics(
    latent: torch.Tensor,
    index: torch.Tensor | None,
    codes: int,
    state: torch.Tensor,
    truth: torch.Tensor,
    traj_index: np.ndarray,
    seed: int,
) -> dict[str, float]:
    """Codebook use and probe errors of one diagnosis (``truth``: normalised hidden actions)."""
    out: dict[str, float] = {}
    if index is not None:
        counts = torch.bincount(index.long().cpu(), minlength=max(codes, 1)).float()
        p = counts[counts > 0] / counts.sum()
        out["lam/codes_used"] = float((counts > 0).sum())
        out["lam/perplexity"] = float(torch.exp(-(p * p.log()).sum()))
    fit = torch.from_numpy(halves(traj_index, seed))
    test = ~fit
    if not bool(test.any()) or not bool(fit.any()):
        return out  # one trajectory: nothing held out to score a probe on
    y = truth.float()
    out["lam/latent_probe_error"] = probe_error(latent[fit].float(), y[fit], latent[test].float(), y[test], seed)
    out["lam/state_probe_error"] = probe_error(state[fit].float(), y[fit], state[test].float(), y[test], seed)
    out["lam/constant_probe_error"] = float((y[test] - y[fit].mean(0)).abs().mean())
    return out


def codebook_collapsed(history: list[tuple[int, float]], warmup_step: int) -> bool | None:
    """True when every diagnosis of ``lam/codes_used`` from ``warmup_step`` on found one code in use;
    None when there is no such diagnosis (no latent model, or a run too short to tell)."""
    after = [v for step, v in history if step >= warmup_step]
    if not after:
        return None
    return all(v <= 1.0 for v in after)


__all__ = ["codebook_collapsed", "halves", "latent_metrics", "probe_error"]
