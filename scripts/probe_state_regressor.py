"""Offline: State-Pseudo's regressor on a cached demonstration file (argv 1; argv 2 scales the states), raw
against BatchNorm (batch statistics) against running statistics; held-out error after 225 / 900 / 3000 steps
(docs/study/README.md). Usage: .venv/bin/python scripts/probe_state_regressor.py DEMOS.hdf5 1.0"""

import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from harness.data import demos

torch.set_num_threads(1)


class Running(nn.Module):
    def __init__(s, d):
        super().__init__()
        s.register_buffer("mean", torch.zeros(d))
        s.register_buffer("var", torch.ones(d))
        s.register_buffer("n", torch.zeros(()))

    def forward(s, x):
        if s.training:
            with torch.no_grad():
                s.n += 1
                s.mean += (x.mean(0) - s.mean) / s.n
                s.var += (x.var(0) - s.var) / s.n
        return (x - s.mean) / (s.var + 1e-5).sqrt()


trajs, _ = demos.load(Path(sys.argv[1]))
scale = float(sys.argv[2])
rng = np.random.default_rng(0)
order = rng.permutation(len(trajs))
nlab = len(trajs) // 10
cat = lambda ts, k: torch.from_numpy(np.concatenate([getattr(t, k) for t in ts])).float()
ls, la = cat([trajs[i] for i in order[:nlab]], "state") * scale, cat([trajs[i] for i in order[:nlab]], "actions")
us, ua = cat([trajs[i] for i in order[nlab:]], "state") * scale, cat([trajs[i] for i in order[nlab:]], "actions")
lo, hi = la.min(0).values, la.max(0).values
norm = lambda a: ((a - (lo + hi) / 2) / ((hi - lo) / 2).clamp(min=1e-6)).clamp(-1, 1)
d = ls.shape[1]
for kind in ("raw", "batch", "running"):
    for seed in (0, 1):
        torch.manual_seed(seed)
        g = torch.Generator().manual_seed(seed)
        pre = {"raw": [], "batch": [nn.BatchNorm1d(d, affine=False, momentum=None)], "running": [Running(d)]}[kind]
        reg = nn.Sequential(
            *pre, nn.Linear(d, 128), nn.GELU(), nn.Linear(128, 128), nn.GELU(), nn.Linear(128, la.shape[1])
        )
        opt = torch.optim.AdamW(reg.parameters(), 1e-3, weight_decay=1e-4)
        errs = []
        for step in range(3000):
            i = torch.randint(0, ls.shape[0], (32,), generator=g)
            loss = F.l1_loss(torch.tanh(reg(ls[i])), norm(la[i]))
            opt.zero_grad()
            loss.backward()
            opt.step()
            if step + 1 in (225, 900, 3000):
                reg.eval()
                with torch.no_grad():
                    errs.append(round(float((torch.tanh(reg(us)) - norm(ua)).abs().mean()), 4))
                reg.train()
        print(kind, "scale", scale, "seed", seed, "held-out error at 225/900/3000:", errs, flush=True)
