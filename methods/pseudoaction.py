"""Pseudo-action self-training with a fixed teacher."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from harness.api.errors import UsageError
from harness.api.method import Method, PseudoLabels
from harness.api.registry import METHODS
from harness.api.ssl import confidence_mask, pseudo_batch


@dataclass
class PseudoActionConfig:
    """Warm-up length, unlabelled loss weight and an optional confidence threshold."""

    warmup_fraction: float = 0.4  # share of the steps spent on labelled data before the teacher is frozen
    lambda_u: float = 1.0
    confidence_threshold: float = 0.0  # 0 keeps every pseudo-action
    # A policy served over openpi's websocket protocol (a real VLA on a GPU machine, or `harness
    # serve`) as the teacher instead of the warmed-up student: it labels each unlabelled frame once
    # (cached by dataset row and checkpointed with the run) from the end of the warm-up on.
    teacher_url: str = ""
    teacher_keymap: str = "harness"
    teacher_timeout_s: float = 60.0

    def validate(self) -> None:
        if self.teacher_url and not self.teacher_url.startswith(("ws://", "wss://")):
            raise UsageError(f"method.teacher_url {self.teacher_url!r} must start with ws:// or wss://")
        if not 0.0 <= self.warmup_fraction < 1.0:
            raise UsageError(f"method.warmup_fraction {self.warmup_fraction:g} must be in [0, 1)")
        if self.lambda_u < 0:
            raise UsageError(f"method.lambda_u {self.lambda_u:g} must be >= 0")


@METHODS.register("pseudoaction")
class PseudoAction(Method):
    """PseudoAction: warm up on labels, freeze a teacher, train on its pseudo-actions for unlabelled data."""

    Config = PseudoActionConfig
    uses_unlabeled = True

    def __init__(self, student, cfg: PseudoActionConfig, optim) -> None:
        super().__init__(student, cfg, optim)
        self.warmup_steps = int(round(cfg.warmup_fraction * optim.total_steps))
        self.teacher = None
        # connected now: an unreachable teacher fails the cell before its run starts
        self.remote = RemoteTeacher(student.spec, cfg) if cfg.teacher_url else None

    def _label(self, unlabeled: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        if self.teacher is self.remote:
            actions = self.remote.actions(unlabeled, self.student.action_horizon).to(unlabeled["state"].device)
            return actions, torch.ones(actions.shape[0], device=actions.device), None
        pred = self.teacher.predict(unlabeled)
        n = pred.actions.shape[0]
        return (
            pred.actions,
            confidence_mask(pred.confidence, self.cfg.confidence_threshold, n, pred.actions.device),
            pred.confidence,
        )

    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        if step >= self.warmup_steps and self.teacher is None:
            # the fixed teacher: copied once, never updated (or the remote one)
            self.teacher = self.remote if self.remote is not None else self.frozen_copy(self.student)
        if self.teacher is None or unlabeled is None:
            return self.supervised_plus_pseudo(labeled, None, 0.0)
        actions, keep, _ = self._label(unlabeled)
        # a rejected frame counts in the denominator, as in fixmatch and semivla (with the default
        # threshold 0 every frame is kept and this is the plain mean)
        out = {"accept_ratio": float(keep.mean())}
        if self.remote is not None:
            out["remote/labelled_frames"] = float(len(self.remote.cache))
        return self.supervised_plus_pseudo(
            labeled, pseudo_batch(unlabeled, actions, self.student.action_horizon), self.cfg.lambda_u, out, keep
        )

    def pseudo_actions(self, unlabeled: dict) -> PseudoLabels | None:
        if self.teacher is None:
            return None
        actions, keep, confidence = self._label(unlabeled)
        return PseudoLabels(actions[:, 0], keep.bool(), confidence)

    def extra_state(self) -> dict[str, Any]:
        if self.remote is not None:
            return {"teacher": None, "remote_active": self.teacher is not None, "remote_cache": self.remote.state()}
        return {"teacher": None if self.teacher is None else self.teacher.state_dict()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        if self.remote is not None:
            self.remote.load(state.get("remote_cache") or {})
            self.teacher = self.remote if state.get("remote_active") else None
        elif state.get("teacher") is not None:
            self.teacher = self.frozen_copy(self.student)
            self.teacher.load_state_dict(state["teacher"])


class RemoteTeacher:
    """Pseudo-actions from a policy served over openpi's protocol, each unlabelled frame asked for once.

    Frames are keyed by their dataset row (trajectory, time step); the cache is part of the method's
    checkpoint, so a resumed run asks for no frame twice. The server sees what a closed-loop episode
    would send it (the frame's images, state and instruction), never an action."""

    def __init__(self, spec, cfg: PseudoActionConfig) -> None:
        from adapters.remote import RemoteBackbone, RemoteConfig

        rc = RemoteConfig(
            url=cfg.teacher_url, keymap=cfg.teacher_keymap, timeout_s=cfg.teacher_timeout_s, tag="teacher"
        )
        self.policy = RemoteBackbone(spec, rc)
        self.cache: dict[tuple[int, int], np.ndarray] = {}

    def actions(self, batch: dict, horizon: int) -> torch.Tensor:
        """(B, k, A) pseudo-actions for an unlabelled batch, k = min(server chunk, ``horizon``)."""
        keys = list(zip(np.asarray(batch["traj_index"]).tolist(), np.asarray(batch["t"]).tolist()))
        missing = [i for i, k in enumerate(keys) if k not in self.cache]
        if missing:
            fields = ("images", "state", "instruction", "history")
            sub = {k: v[missing] for k, v in batch.items() if k in fields}
            chunks = self.policy.predict(sub, with_confidence=False).actions.numpy()
            for i, chunk in zip(missing, chunks):
                self.cache[keys[i]] = chunk
        return torch.from_numpy(np.stack([self.cache[k][:horizon] for k in keys]))

    def state(self) -> dict[str, torch.Tensor]:
        if not self.cache:
            return {}
        keys = sorted(self.cache)
        return {"keys": torch.tensor(keys), "actions": torch.from_numpy(np.stack([self.cache[k] for k in keys]))}

    def load(self, state: dict[str, torch.Tensor]) -> None:
        if state:
            self.cache = {tuple(k): a for k, a in zip(state["keys"].tolist(), state["actions"].numpy())}
