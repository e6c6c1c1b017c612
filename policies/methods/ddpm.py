"""DDPM (Ho et al. 2020) with 100 training steps, and its DDPM and DDIM samplers.

The network predicts the noise ε of z_t = √ᾱ_t a + √(1 − ᾱ_t) ε (squared-cosine schedule,
as Diffusion Policy), or, with DiffusionConfig.prediction = "sample", the clean trajectory a
itself (Diffusion Policy's prediction_type "sample"). Samplers on the same model (the scheduler is written here; the
formulas are those of diffusers' DDPMScheduler / DDIMScheduler with clip_sample and
"leading" timestep spacing):

  ddpm:N  ancestral sampling on N timesteps evenly strided over the 100 (N = 100: plain DDPM)
  ddim:N  deterministic DDIM (η = 0) on N strided timesteps (the paper uses 20)
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
import torch.nn.functional as F

from policies.config import RunConfig
from policies.methods import Plan


def make_betas(train_steps: int, schedule: str) -> np.ndarray:
    if schedule == "squaredcos_cap_v2":       # Nichol & Dhariwal 2021, cosine ᾱ
        abar = lambda u: math.cos((u + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
        return np.array([min(1 - abar((i + 1) / train_steps) / abar(i / train_steps), 0.999)
                         for i in range(train_steps)])
    if schedule == "linear":
        return np.linspace(1e-4, 0.02, train_steps)
    raise ValueError(f"beta schedule {schedule!r}: expected 'squaredcos_cap_v2' or 'linear'")


class DDPM:
    samplers = {"ddpm": 100, "ddim": 20}     # plain DDPM, and the paper's DDIM with 20 steps
    paper_ms = {"ddpm": 178.0, "ddim": 39.0}  # the paper's inference time at those steps (Fig. 4)

    @staticmethod
    def max_steps(cfg: RunConfig) -> int:
        return cfg.diffusion.train_steps     # both sample on a subset of the training steps

    def __init__(self, cfg: RunConfig):
        self.train_steps = int(cfg.diffusion.train_steps)
        self.clip = bool(cfg.diffusion.clip_sample)
        self.prediction = cfg.diffusion.prediction
        if self.prediction not in ("epsilon", "sample"):
            raise ValueError(f"diffusion prediction {self.prediction!r}: expected 'epsilon' "
                             "or 'sample'")
        self.alphas_cumprod = np.cumprod(1.0 - make_betas(self.train_steps,
                                                          cfg.diffusion.beta_schedule))
        self._acp = {}      # per device, for training

    def loss(self, model, state: torch.Tensor, action: torch.Tensor, *,
             generator: torch.Generator | None = None) -> torch.Tensor:
        dev = action.device
        if dev not in self._acp:
            self._acp[dev] = torch.tensor(self.alphas_cumprod, dtype=torch.float32, device=dev)
        t = torch.randint(0, self.train_steps, (action.shape[0],), generator=generator,
                          device=dev)
        eps = torch.randn(action.shape, generator=generator, device=dev)
        ab = self._acp[dev][t][:, None, None]
        z = ab.sqrt() * action + (1 - ab).sqrt() * eps
        return F.mse_loss(model(z, t.float(), state), eps if self.prediction == "epsilon"
                          else action)

    def timesteps(self, steps: int) -> list[int]:
        stride = self.train_steps // steps
        return [int(i * stride) for i in range(steps)][::-1]

    def plan(self, kind: str, steps: int):
        ts = self.timesteps(steps)
        prev = ts[1:] + [-1]
        acp = self.alphas_cumprod
        ab = [float(acp[t]) for t in ts]
        ab_prev = [float(acp[p]) if p >= 0 else 1.0 for p in prev]
        cls = AncestralPlan if kind == "ddpm" else DDIMPlan
        return cls(ts, ab, ab_prev, self.clip, self.prediction)


class _Plan(Plan):
    """Precomputed coefficients of one sampler; its steps module (AncestralSteps, DDIMSteps)
    does the few tensor ops per step."""

    def __init__(self, ts, ab, ab_prev, clip, prediction="epsilon"):
        self.steps = len(ts)
        self.net_times = torch.tensor(ts, dtype=torch.float32)
        self.ts, self.clip, self.eps_pred = ts, clip, prediction == "epsilon"
        self.a = [math.sqrt(1 - x) for x in ab]          # ε coefficient in y
        self.lim = [math.sqrt(x) for x in ab]            # √ᾱ: clip bound of y
        self._coefficients(ab, ab_prev)


class AncestralPlan(_Plan):
    def _coefficients(self, ab, ab_prev):
        self.c_z, self.c_y, sigma = [], [], []
        for t, a, ap in zip(self.ts, ab, ab_prev):
            alpha, beta = a / ap, 1 - a / ap
            self.c_z.append(math.sqrt(alpha) * (1 - ap) / (1 - a))
            self.c_y.append(math.sqrt(ap) * beta / (1 - a) / math.sqrt(a))   # x0 = y / √ᾱ
            # "fixed small" posterior variance; no noise on the last step
            sigma.append(math.sqrt(max((1 - ap) / (1 - a) * beta, 1e-20)) if t > 0 else 0.0)
        self.sigma = torch.tensor(sigma, dtype=torch.float32)

    def draw(self, shape, *, generator, device):
        z = torch.randn(shape, generator=generator, device=device)
        noise = torch.randn((self.steps, *shape), generator=generator, device=device)
        return z, noise.mul_(self.sigma.to(device).view(-1, *([1] * len(shape))))

    def steps_module(self, trunk) -> nn.Module:
        return AncestralSteps(trunk, self)


class DDIMPlan(_Plan):
    def _coefficients(self, ab, ab_prev):
        # z' = √ᾱ' x0 + √(1 − ᾱ') ε with the clipped x0 = y / √ᾱ and the network's own ε (as
        # diffusers' default; re-deriving ε from the clipped x0 would lock in the clipped
        # early guesses, which are noise).
        self.k_y = [math.sqrt(ap) / math.sqrt(a) for a, ap in zip(ab, ab_prev)]
        self.k_eps = [math.sqrt(1 - ap) for ap in ab_prev]

    def draw(self, shape, *, generator, device):
        return torch.randn(shape, generator=generator, device=device), torch.empty(0, device=device)

    def steps_module(self, trunk) -> nn.Module:
        return DDIMSteps(trunk, self)


class _Steps(nn.Module):
    """A DDPM sampler's steps over `trunk`, TorchScript-compatible (inference scripts them
    whole). With y = z − √(1 − ᾱ) ε the predicted clean sample is x0 = y / √ᾱ, and clipping
    x0 to [-1, 1] is clipping y to ±√ᾱ, which saves an op per step."""

    def __init__(self, trunk: nn.Module, plan: _Plan):
        super().__init__()
        self.trunk, self.steps = trunk, plan.steps
        self.clip, self.eps_pred = bool(plan.clip), bool(plan.eps_pred)
        self.a: list[float] = list(plan.a)        # ε coefficient in y
        self.lim: list[float] = list(plan.lim)    # √ᾱ: clip bound of y

    def _y(self, z: torch.Tensor, out: torch.Tensor, i: int) -> torch.Tensor:
        """y = √ᾱ x0 from the network output (ε, or x0 itself), clipped."""
        if self.eps_pred:
            y = torch.add(z, out, alpha=-self.a[i])
        else:
            y = out.mul(self.lim[i])
        if self.clip:
            y = y.clamp_(-self.lim[i], self.lim[i])
        return y


class AncestralSteps(_Steps):
    def __init__(self, trunk: nn.Module, plan: AncestralPlan):
        super().__init__(trunk, plan)
        self.c_z: list[float] = list(plan.c_z)
        self.c_y: list[float] = list(plan.c_y)

    def forward(self, film: torch.Tensor, z0: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        z = z0.clone()
        for i in range(self.steps):
            out = self.trunk(z, film[i])
            # (x0 clipped, factor) with y = factor · x0: for x0 prediction the network's
            # output is clipped in place and √ᾱ goes into the coefficient (one op less)
            if self.eps_pred:
                y, k = self._y(z, out, i), 1.0
            else:
                y, k = (out.clamp_(-1.0, 1.0) if self.clip else out), self.lim[i]
            z.mul_(self.c_z[i]).add_(y, alpha=self.c_y[i] * k).add_(noise[i])
        return z


class DDIMSteps(_Steps):
    def __init__(self, trunk: nn.Module, plan: DDIMPlan):
        super().__init__(trunk, plan)
        self.k_y: list[float] = list(plan.k_y)
        self.k_eps: list[float] = list(plan.k_eps)

    def forward(self, film: torch.Tensor, z0: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        z = z0
        for i in range(self.steps):
            out = self.trunk(z, film[i])
            # the noise the network implies: its output, or (z − √ᾱ x0)/√(1 − ᾱ)
            eps = out if self.eps_pred else torch.add(z, out, alpha=-self.lim[i]).mul_(1.0 / self.a[i])
            y = self._y(z, out, i)
            z = torch.add(y.mul_(self.k_y[i]), eps, alpha=self.k_eps[i])
        return z


METHOD = DDPM
