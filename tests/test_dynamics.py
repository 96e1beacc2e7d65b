"""Inverse dynamics and the latent action model on toy sequences with known motion."""

import pytest
import torch

from methods.dynamics import InverseDynamics, LatentActionModel

DIRS = torch.tensor([[1, 0], [-1, 0], [0, 1], [0, -1]])


def _toy(n: int, g: torch.Generator, size: int = 16):
    """A bright square moving 2 px in one of four directions; the direction is the 'action'."""
    pos = torch.randint(3, size - 5, (n, 2), generator=g)
    which = torch.randint(0, 4, (n,), generator=g)
    nxt = pos + 2 * DIRS[which]
    img = torch.zeros(n, 1, size, size, 3, dtype=torch.uint8)
    img2 = torch.zeros_like(img)
    for i in range(n):
        img[i, 0, pos[i, 0] : pos[i, 0] + 2, pos[i, 1] : pos[i, 1] + 2] = 255
        img2[i, 0, nxt[i, 0] : nxt[i, 0] + 2, nxt[i, 1] : nxt[i, 1] + 2] = 255
    return {"images": img, "next_images": img2, "state": torch.zeros(n, 2), "next_state": torch.zeros(n, 2)}, which


@pytest.mark.slow
def test_latent_action_codebook_is_used_not_collapsed():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    lam = LatentActionModel(cameras=1, state_dim=2, action_dim=2, codes=8, dim=8, size=16)
    opt = torch.optim.Adam(lam.parameters(), lr=2e-3)
    for step in range(300):
        batch, _ = _toy(64, g)
        z, q, idx, vq = lam.encode(batch)
        loss = lam.reconstruction_loss(batch, q) + vq
        opt.zero_grad()
        loss.backward()
        opt.step()
        if (step + 1) % 50 == 0:
            lam.vq.restart_dead(z.detach(), g)
    lam.eval()
    batch, which = _toy(256, g)
    _, _, idx, _ = lam.encode(batch)
    assert len(idx.unique()) >= 3  # several codes in use, not one
    # codes carry the motion: the majority code of each direction is mostly distinct
    majority = {int(d): int(idx[which == d].mode().values) for d in range(4)}
    assert len(set(majority.values())) >= 3


def test_inverse_dynamics_learns_toy_motion():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    idm = InverseDynamics(cameras=1, state_dim=2, action_dim=2, size=16)
    opt = torch.optim.Adam(idm.parameters(), lr=2e-3)
    for _ in range(300):
        batch, which = _toy(64, g)
        loss = (idm(batch) - 0.8 * DIRS[which].float()).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    batch, which = _toy(256, g)
    with torch.no_grad():
        err = (idm(batch) - 0.8 * DIRS[which].float()).abs().mean()
    assert err < 0.25
