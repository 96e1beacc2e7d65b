"""Mean Teacher (Tarvainen & Valpola, 2017) for action prediction."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from harness.api.errors import UsageError
from harness.api.method import Method, PseudoLabels
from harness.api.registry import METHODS
from harness.api.ssl import ema_update, pseudo_batch, sigmoid_rampup
from methods.views import ViewConfig, weak_view, with_images


@dataclass
class MeanTeacherConfig(ViewConfig):
    """EMA decay, consistency weight and its ramp-up; view strengths from ViewConfig."""

    ema_decay: float = 0.99
    lambda_u: float = 1.0
    rampup_fraction: float = 0.3  # share of the steps over which the consistency weight ramps up

    def validate(self) -> None:
        if not 0.0 <= self.ema_decay < 1.0:
            raise UsageError(f"method.ema_decay {self.ema_decay:g} must be in [0, 1)")


@METHODS.register("meanteacher")
class MeanTeacher(Method):
    """MeanTeacher: the student matches an EMA teacher's actions on differently perturbed unlabelled frames.

    The teacher and the student see *independent* noisy views, and the consistency target is the
    teacher's (detached) action, so the unlabelled loss has a gradient on the student. (USB's
    MeanTeacher compares the teacher with itself, so its unlabelled term never trains anything.)
    The target is the teacher's decoded action, fed to the backbone's own loss, so the same code
    serves token, regression, diffusion and flow heads.
    """

    Config = MeanTeacherConfig
    uses_unlabeled = True

    def __init__(self, student, cfg: MeanTeacherConfig, optim) -> None:
        super().__init__(student, cfg, optim)
        self.teacher = self.frozen_copy(student)
        self.rampup_steps = int(cfg.rampup_fraction * optim.total_steps)

    def train_step(self, labeled: dict, unlabeled: dict | None, step: int) -> dict[str, float]:
        pseudo, weight, out = None, 0.0, {}
        if unlabeled is not None:
            teacher_view = with_images(unlabeled, weak_view(unlabeled["images"], self.cfg, self.generator))
            student_view = with_images(unlabeled, weak_view(unlabeled["images"], self.cfg, self.generator))
            pseudo = pseudo_batch(student_view, self.teacher.predict(teacher_view).actions)
            weight = self.cfg.lambda_u * sigmoid_rampup(step, self.rampup_steps)
            out["unsup_weight"] = weight
        out = self.supervised_plus_pseudo(labeled, pseudo, weight, out)
        ema_update(self.teacher, self.student, self.cfg.ema_decay)
        return out

    def pseudo_actions(self, unlabeled: dict) -> PseudoLabels | None:
        pred = self.teacher.predict(unlabeled)
        return PseudoLabels(pred.actions[:, 0], pred.actions.new_ones(pred.actions.shape[0]).bool())

    def extra_state(self) -> dict[str, Any]:
        return {"teacher": self.teacher.state_dict()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.teacher.load_state_dict(state["teacher"])
