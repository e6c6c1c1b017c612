"""Supervised behaviour cloning baseline (paper Table of §IV): same U-Net, fixed input.

The network sees a zero trajectory and timestep 0 and regresses the demonstrated trajectory
with the mean squared error, so it predicts the conditional mean: with two modes for one
state it lands between them, which is what the generative methods avoid.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from policies.config import RunConfig
from policies.methods import Plan


class Supervised:
    samplers = {"supervised": None}  # one network evaluation, no step count
    paper_ms = {"supervised": 3.0}   # the paper's inference time (Fig. 4)

    @staticmethod
    def max_steps(cfg: RunConfig) -> int:
        return 1

    def __init__(self, cfg: RunConfig):
        pass

    def loss(self, model, state: torch.Tensor, action: torch.Tensor, *,
             generator: torch.Generator | None = None) -> torch.Tensor:
        zeros = torch.zeros_like(action)
        t = torch.zeros(action.shape[0], device=action.device)
        return F.mse_loss(model(zeros, t, state), action)

    def plan(self, kind: str, steps: int) -> "DirectPlan":
        return DirectPlan()


class DirectPlan(Plan):
    steps = 1
    net_times = torch.zeros(1)

    def draw(self, shape, *, generator, device) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.zeros(shape, device=device), torch.empty(0, device=device)  # nothing random

    def steps_module(self, trunk) -> nn.Module:
        return DirectStep(trunk)


class DirectStep(nn.Module):
    """The one evaluation of `trunk` (TorchScript-compatible: inference scripts it)."""

    def __init__(self, trunk: nn.Module):
        super().__init__()
        self.trunk = trunk

    def forward(self, film: torch.Tensor, z0: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        return self.trunk(z0, film[0])


METHOD = Supervised
