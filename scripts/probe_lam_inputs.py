"""Offline: a latent action model on a suite's cached demonstrations, raw against standardised proprio,
trained as LAM-Pseudo trains it (batches of 32 labelled + 32 unlabelled pairs, AdamW 1e-3, restarts every
50 steps), then the harness's diagnostics: codes used, perplexity, latent / state / constant probe errors (docs/study/README.md).
Usage: .venv/bin/python scripts/probe_lam_inputs.py DEMOS.hdf5 STEPS [THREADS]"""

import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from harness.data import demos
from harness.training.diagnostics import latent_metrics
from methods.dynamics import LatentActionModel

path, steps = Path(sys.argv[1]), int(sys.argv[2])
torch.set_num_threads(int(sys.argv[3]) if len(sys.argv) > 3 else 1)
trajs, _ = demos.load(path)
cams = list(trajs[0].images)


def pairs(ts):
    im = np.concatenate([np.stack([t.images[c][:-1] for c in cams], 1) for t in ts])
    nx = np.concatenate([np.stack([t.images[c][1:] for c in cams], 1) for t in ts])
    s = np.concatenate([t.state[:-1] for t in ts])
    sn = np.concatenate([t.state[1:] for t in ts])
    a = np.concatenate([t.actions[:-1] for t in ts])
    ti = np.concatenate([np.full(len(t) - 1, i) for i, t in enumerate(ts)])
    return (
        dict(
            images=torch.from_numpy(im),
            next_images=torch.from_numpy(nx),
            state=torch.from_numpy(s).float(),
            next_state=torch.from_numpy(sn).float(),
        ),
        torch.from_numpy(a).float(),
        ti,
    )


rng = np.random.default_rng(0)
order = rng.permutation(len(trajs))
nlab = max(1, len(trajs) // 10)
lab, lab_a, _ = pairs([trajs[i] for i in order[:nlab]])
unl, unl_a, unl_ti = pairs([trajs[i] for i in order[nlab:]])
lo, hi = lab_a.min(0).values, lab_a.max(0).values
norm = lambda a: ((a - (lo + hi) / 2) / ((hi - lo) / 2).clamp(min=1e-6)).clamp(-1, 1)
print(
    f"{len(trajs)} demos, {lab['state'].shape[0]} labelled pairs, {unl['state'].shape[0]} unlabelled; state std "
    f"{unl['state'].std(0).min():.4f}-{unl['state'].std(0).max():.4f}, one-step change std "
    f"{(unl['next_state'] - unl['state']).std(0).min():.5f}-{(unl['next_state'] - unl['state']).std(0).max():.5f}",
    flush=True,
)
probe_idx = torch.from_numpy(rng.choice(unl["state"].shape[0], 2048, replace=False))


def take(d, i):
    return {k: v[i] for k, v in d.items()}


for standardize in (False, True):
    t0 = time.time()
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    lam = LatentActionModel(
        len(cams), lab["state"].shape[1], lab_a.shape[1], codes=64, dim=16, size=16, standardize=standardize
    )
    opt = torch.optim.AdamW(lam.parameters(), 1e-3, weight_decay=1e-4)
    for step in range(steps):
        i = torch.randint(0, lab["state"].shape[0], (32,), generator=g)
        j = torch.randint(0, unl["state"].shape[0], (32,), generator=g)
        b = {k: torch.cat([lab[k][i], unl[k][j]]) for k in lab}
        lam.train()
        z, q, idx, vq = lam.encode(b)
        act = F.l1_loss(lam.decode_action(q[:32].detach(), b["state"][:32]), norm(lab_a[i]))
        loss = lam.reconstruction_loss(b, q) + vq + act
        opt.zero_grad()
        loss.backward()
        opt.step()
        if (step + 1) % 50 == 0:
            lam.vq.restart_dead(z.detach(), g)
    lam.eval()
    with torch.no_grad():
        pb = take(unl, probe_idx)
        _, q, idx, _ = lam.encode(pb)
        pseudo = float((lam.decode_action(q, pb["state"]) - norm(unl_a[probe_idx])).abs().mean())
    m = latent_metrics(q, idx, 64, pb["state"], norm(unl_a[probe_idx]), unl_ti[probe_idx.numpy()], 0)
    print(
        f"standardize={standardize} steps={steps}: pseudo-action error {pseudo:.3f} "
        + " ".join(f"{k}={v:.3f}" for k, v in m.items())
        + f" ({time.time() - t0:.0f}s)",
        flush=True,
    )
