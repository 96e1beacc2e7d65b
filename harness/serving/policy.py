"""A trained harness policy as a server sees it: built from a finished run (or the folder of its
artifacts), it answers openpi-style observations with action chunks and describes itself in metadata.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from harness.api.wire import BATCH_KEY, keymap
from harness.experiments.policy import TrainedPolicy, load_policy


class ObservationError(ValueError):
    """An observation the policy cannot read; its message goes back to the client as the error."""


class ServedPolicy:
    """A harness policy answering ``infer(obs)`` with ``{"actions": (chunk, dim)}`` (or, for a
    batched request, (batch, chunk, dim)), in the suite's units, deterministically."""

    def __init__(self, trained: TrainedPolicy, keys: str = "harness") -> None:
        self.cfg, self.source, self.spec, self.backbone = trained.cfg, trained.source, trained.spec, trained.backbone
        self.keys = keymap(keys, self.spec.obs.cameras)
        self.keymap_name = keys
        self.instruction_id = {s: i for i, s in enumerate(self.spec.instructions)}
        self.pretrained = bool(self.cfg.pretrain.use)

    def pin_numerics(self) -> None:
        """Threads and deterministic kernels as the cell evaluated with: the same numbers (process-wide)."""
        torch.set_num_threads(self.cfg.train.threads)
        torch.use_deterministic_algorithms(True)

    @classmethod
    def load(cls, source: str, keys: str = "harness") -> ServedPolicy:
        """``source``: a finished run's id in this data directory, or a folder with its artifacts."""
        return cls(load_policy(source), keys)

    # -- the protocol -----------------------------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        """What a client needs to talk to this policy (sent on connect)."""
        cfg, spec, b = self.cfg, self.spec, self.backbone
        norm = b.normalizer
        return {
            "server": "harness",
            "name": f"{cfg.method}-{cfg.backbone}-{cfg.suite}-{cfg.label_regime}-s{cfg.seed}",
            "source": self.source,
            "backbone": cfg.backbone,
            "method": cfg.method,
            "suite": cfg.suite,
            "config_hash": cfg.config_hash(),
            "action_dim": spec.action.dim,
            "action_horizon": int(b.action_horizon),
            "execute_steps": int(b.execute_steps),
            "temporal_ensemble": b.temporal_ensemble,
            "obs_window": int(b.obs_window),
            "cameras": list(spec.obs.cameras),
            "image_size": spec.obs.image_size,
            "state_dim": spec.obs.state_dim,
            "keymap": self.keymap_name,
            "observation_keys": self.keys.keys(),
            "instructions": list(spec.instructions),
            "normalizer": {
                "q01": norm.q01.tolist(),
                "q99": norm.q99.tolist(),
                "fitted_on": "the pretraining source tasks' actions"
                if self.pretrained
                else "the labelled target actions",
            },
            "batched": True,
        }

    def infer(self, obs: dict) -> dict[str, Any]:
        """Actions for one observation (or a batch, when ``obs`` carries ``BATCH_KEY``)."""
        batched = BATCH_KEY in obs
        batch = self._batch(obs, int(obs[BATCH_KEY]) if batched else None)
        with torch.inference_mode():  # as closed-loop evaluation: nothing is differentiated
            actions = self.backbone.predict(batch, with_confidence=False).actions.float().cpu().numpy()
        return {"actions": actions if batched else actions[0]}

    def _batch(self, obs: dict, n: int | None) -> dict[str, torch.Tensor]:
        spec = self.spec
        size = spec.obs.image_size

        def field(key: str) -> Any:
            if key not in obs:
                raise ObservationError(
                    f"observation lacks {key!r}; this policy reads: {', '.join(self.keys.keys())} (got: "
                    f"{', '.join(map(str, obs))})"
                )
            return obs[key]

        def images(value: Any, key: str, lead: int) -> np.ndarray:
            arr = np.asarray(value)
            if arr.ndim != lead + 3 or arr.shape[-1] != 3:
                raise ObservationError(f"{key} has shape {arr.shape}; expected {'(N, ' * (lead > 0)}H, W, 3) images")
            if arr.dtype != np.uint8:
                raise ObservationError(f"{key} is {arr.dtype}; images are uint8")
            if arr.shape[-3:-1] != (size, size):
                from openpi_client.image_tools import resize_with_pad

                flat = arr.reshape(-1, *arr.shape[-3:])
                arr = np.stack([resize_with_pad(im, size, size) for im in flat]).reshape(*arr.shape[:-3], size, size, 3)
            return arr

        lead = 0 if n is None else 1
        cams = [images(field(key), key, lead) for _, key in self.keys.cameras]
        imgs = np.stack(cams, axis=lead)  # (B?, cameras, H, W, 3)
        state = np.asarray(field(self.keys.state), dtype=np.float32)
        if state.shape[-1:] != (spec.obs.state_dim,) or state.ndim != lead + 1:
            raise ObservationError(
                f"{self.keys.state} has shape {state.shape}; expected ({spec.obs.state_dim},) per frame"
            )
        prompts = field(self.keys.prompt)
        prompts = [prompts] if n is None else list(prompts)
        ids = []
        for p in prompts:
            if p not in self.instruction_id:
                known = "; ".join(list(self.instruction_id)[:6])
                raise ObservationError(f"unknown prompt {p!r}; this policy knows: {known}")
            ids.append(self.instruction_id[p])
        batch = {
            "images": torch.from_numpy(imgs if n is not None else imgs[None]),
            "state": torch.from_numpy(state if n is not None else state[None]),
            "instruction": torch.tensor(ids),
        }
        if self.backbone.obs_window > 1:
            key = self.keys.history
            if key is None:
                raise ObservationError("this policy observes a window of frames: only key map 'harness' carries them")
            hist = [images(field(f"{key}/{cam}"), f"{key}/{cam}", lead + 1) for cam, _ in self.keys.cameras]
            h = np.stack(hist, axis=lead + 1)  # (B?, W-1, cameras, H, W, 3)
            batch["history"] = torch.from_numpy(h if n is not None else h[None])
        if len({len(v) for v in batch.values()}) != 1:
            raise ObservationError(f"a batched request of {n} has fields of different lengths")
        return batch
