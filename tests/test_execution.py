"""How predicted chunks become actions (open-loop queue, temporal ensembling), and what the
closed-loop evaluation feeds a policy with an observation window."""

import numpy as np
import pytest
import torch

from harness.api.backbone import Prediction
from harness.api.registry import SUITES, load_plugins
from harness.api.specs import PolicySpec
from harness.evaluation.closed_loop import evaluate
from harness.evaluation.execution import ChunkQueue, TemporalEnsemble

load_plugins()


def test_chunk_queue_and_temporal_ensemble():
    q = ChunkQueue(2)
    assert q.needs_prediction()
    q.push(np.arange(4.0)[:, None])
    assert [float(q.next_action()[0]) for _ in range(2)] == [0.0, 1.0] and q.needs_prediction()
    te = TemporalEnsemble(decay=0.5)
    chunks = [np.array([[0.0], [1.0], [2.0]]), np.array([[10.0], [11.0], [12.0]]), np.array([[20.0], [21.0], [22.0]])]
    out = []
    for c in chunks:
        te.push(c)
        out.append(float(te.next_action()[0]))
    w = np.exp(-0.5 * np.arange(3))
    assert out[0] == 0.0
    assert out[1] == pytest.approx((w[0] * 1 + w[1] * 10) / w[:2].sum())
    assert out[2] == pytest.approx((w[0] * 2 + w[1] * 11 + w[2] * 20) / w.sum())
    te.push(np.array([[30.0], [31.0], [32.0]]))  # the first chunk has no step 3: dropped
    assert float(te.next_action()[0]) == pytest.approx((w[0] * 12 + w[1] * 21 + w[2] * 30) / w.sum())


class _Recorder(torch.nn.Module):
    """A stand-in policy that records what evaluation feeds it and returns a fixed chunk."""

    action_horizon, execute_steps, obs_window, temporal_ensemble = 3, 3, 3, 0.1

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim, self.batches = dim, []

    def predict(self, batch, **kw):
        self.batches.append({k: v.clone() for k, v in batch.items()})
        b = batch["state"].shape[0]
        # Full force: a weak push on the rewired point mass moves the ball less than a pixel in 6 steps.
        return Prediction(actions=torch.full((b, self.action_horizon, self.dim), 1.0))


def test_evaluation_feeds_the_observation_window_and_predicts_every_step_when_ensembling():
    suite = SUITES.get("dmc-point-mass").cls()
    task = suite.tasks()[0]
    spec = PolicySpec(suite.obs_spec(16), suite.action_spec(), suite.all_instructions())
    policy = _Recorder(spec.action.dim)
    recs = evaluate(
        policy, suite, [task], spec, episodes_per_task=1, parallel_envs=1, workers=0, image_size=16, max_episode_steps=6
    )
    assert recs[0].steps == 6 and len(policy.batches) == 6  # ensembling: a prediction every step
    frames = [b["images"][0] for b in policy.batches]
    hist = [b["history"][0] for b in policy.batches]
    assert hist[0].shape == (2, *frames[0].shape)
    assert torch.equal(hist[0][0], frames[0]) and torch.equal(hist[0][1], frames[0])  # start: the first frame
    assert (
        torch.equal(hist[1][1], frames[0]) and torch.equal(hist[3][0], frames[1]) and torch.equal(hist[3][1], frames[2])
    )
    assert not torch.equal(frames[0], frames[5])  # the episode moved
