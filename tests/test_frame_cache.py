import numpy as np
import torch

from methods.frame_cache import FrameCache


def _encoder(calls):
    def encode(images):
        calls.append(len(images))
        return images.float().flatten(1)[:, :3] * 2.0

    return encode


def _images(rows):
    return torch.tensor(rows, dtype=torch.float32)[:, None].repeat(1, 4)  # a frame's pixels are its row


def test_lookup_encodes_only_unseen_rows_in_one_call_and_returns_their_features():
    cache, calls = FrameCache(), []
    encode = _encoder(calls)
    rows_a, rows_b = np.array([3, 1, 3]), np.array([7, 1])
    out = cache.lookup([("u", rows_a, _images(rows_a)), ("l", rows_b, _images(rows_b))], encode)
    assert calls == [5]  # one encoder call for both parts
    assert torch.equal(out[0], encode(_images(rows_a))) and torch.equal(out[1], encode(_images(rows_b)))
    calls.clear()
    rows_c = np.array([1, 3, 12])
    out = cache.lookup([("u", rows_c, _images(rows_c))], encode)
    assert calls == [1]  # rows 1 and 3 of "u" are known; row 12 grows the table
    assert torch.equal(out[0], encode(_images(rows_c)))
    calls.clear()
    cache.lookup([("u", rows_a, _images(rows_a))], encode)
    assert calls == []
    assert len(cache) == 3 + 2  # "u": 1, 3, 12; "l": 1, 7 (the same row of another dataset is another frame)


def test_state_dict_round_trip_restores_every_row():
    cache, calls = FrameCache(), []
    rows = np.array([0, 5, 9])
    cache.lookup([("u", rows, _images(rows))], _encoder(calls))
    other = FrameCache()
    other.load_state_dict(cache.state_dict())
    calls.clear()
    out = other.lookup([("u", rows, _images(rows))], _encoder(calls))
    assert calls == [] and torch.equal(out[0], _images(rows)[:, :3] * 2.0)
