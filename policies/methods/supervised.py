"""Supervised behaviour cloning baseline (paper Table of §IV): same U-Net, fixed input.

The network sees a zero trajectory and timestep 0 and regresses the demonstrated trajectory
with the mean squared error, so it predicts the conditional mean: with two modes for one
state it lands between them, which is what the generative methods avoid.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from policies.config import RunConfig


class Supervised:
    samplers = {"supervised": None}  # one network evaluation, no step count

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


class DirectPlan:
    steps = 1
    net_times = torch.zeros(1)

    def run(self, trunk, film: torch.Tensor, shape, *, generator, device) -> torch.Tensor:
        return trunk(torch.zeros(shape, device=device), film[0])


METHOD = Supervised
