"""Flow Matching (paper §III-C): learn the velocity that carries N(0, I) onto the data.

Training: a_src ~ N(0, I), t ~ U[0, 1], z_t = (1 − t) a_src + t a_dst, and the network f(z_t,
t, s) regresses a_dst − a_src (the straight-line velocity). Inference: Euler integration of
dz/dt = f(z, t, s) from t = 0 to 1 in N equal steps (`flow:N`; the paper uses 20).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from policies.config import RunConfig
from policies.methods import Plan


class FlowMatching:
    samplers = {"flow": 20}          # the paper's 20 Euler steps
    paper_ms = {"flow": 35.0}        # the paper's inference time at 20 steps (Fig. 4)

    @staticmethod
    def max_steps(cfg: RunConfig) -> int:
        return 1000                  # t is continuous: any count works; more is only slower

    def __init__(self, cfg: RunConfig):
        self.time_scale = float(cfg.flow.time_scale)

    def loss(self, model, state: torch.Tensor, action: torch.Tensor, *,
             generator: torch.Generator | None = None) -> torch.Tensor:
        src = torch.randn(action.shape, generator=generator, device=action.device)
        t = torch.rand(action.shape[0], generator=generator, device=action.device)
        tt = t[:, None, None]
        z = (1 - tt) * src + tt * action
        return F.mse_loss(model(z, t * self.time_scale, state), action - src)

    def plan(self, kind: str, steps: int) -> "EulerPlan":
        return EulerPlan(steps, self.time_scale)


class EulerPlan(Plan):
    """N Euler steps at t = 0, 1/N, …, (N−1)/N."""

    def __init__(self, steps: int, time_scale: float):
        self.steps = steps
        self.net_times = torch.arange(steps, dtype=torch.float32) / steps * time_scale
        self.dt = 1.0 / steps

    def draw(self, shape, *, generator, device) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.randn(shape, generator=generator, device=device), torch.empty(0, device=device)

    def steps_module(self, trunk) -> nn.Module:
        return EulerSteps(trunk, self.steps, self.dt)


class EulerSteps(nn.Module):
    """The Euler steps over `trunk` (TorchScript-compatible: inference scripts it whole)."""

    def __init__(self, trunk: nn.Module, steps: int, dt: float):
        super().__init__()
        self.trunk, self.steps, self.dt = trunk, steps, dt

    def forward(self, film: torch.Tensor, z0: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        z = z0.clone()
        for i in range(self.steps):
            z.add_(self.trunk(z, film[i]), alpha=self.dt)
        return z


METHOD = FlowMatching
