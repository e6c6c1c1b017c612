"""The 1-D convolutional U-Net of the paper (§III-D): residual blocks, FiLM conditioning.

Structure as Diffusion Policy's ConditionalUnet1D (real-stanford/diffusion_policy), written
anew: the trajectory (horizon 32 × 13 channels) is convolved along time; a global
conditioning vector [timestep embedding, encoded state s_k] modulates every residual block
with a per-channel scale and bias (FiLM). Down path [32, 64, 64] with kernel 5, group norm,
Mish; two down-samplings (32 → 16 → 8 steps), two middle blocks, two up levels with skip
connections, a final conv block and a 1×1 projection back to 13 channels.

Parameter count. With FiLM predicting scale and bias (Diffusion Policy's
cond_predict_scale=True) the count for one tag (state 30, action 13) is
  508,013 + 1,384·(d + 30) + 8·d² + 9·d  for a timestep embedding of size d
(the timestep MLP is d → 4d → d). d = 88 gives 666,373, 0.05 % above the paper's 666,029;
no even d (the sinusoid needs one) lands closer, and DP's default d = 256 would give 1.3 M.

Two differences from DP's code, both for speed and neither changing the function:
  * every block's FiLM generator (Mish → Linear(cond, 2·channels)) reads the same vector,
    so they are one Linear whose output is sliced per block (same parameter count);
  * the network is split into `conditioning(t, s)` (timestep MLP + FiLM, for any number of
    timesteps at once) and `trunk(x, film)` (the convolutions). A sampler computes the FiLM
    coefficients of all its steps in one matrix product and then runs only the trunk per
    step, which policies/inference.py also traces with torch.jit to cut Python overhead.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from policies.config import ModelConfig


class SinusoidalEmbedding(nn.Module):
    """Transformer-style sin/cos code of a scalar timestep (no parameters)."""

    def __init__(self, dim: int):
        super().__init__()
        if dim % 2 or dim < 4:
            raise ValueError(f"timestep embedding size {dim}: expected an even number ≥ 4")
        half = dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half) / (half - 1))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        arg = t.to(self.freqs.dtype)[:, None] * self.freqs[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class ConvBlock(nn.Module):
    """Conv1d → GroupNorm → Mish, length-preserving."""

    def __init__(self, cin: int, cout: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.conv = nn.Conv1d(cin, cout, kernel_size, padding=kernel_size // 2)
        self.norm = nn.GroupNorm(n_groups, cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.mish(self.norm(self.conv(x)))


class ResidualBlock(nn.Module):
    """Two conv blocks, FiLM between them, 1×1 conv on the skip path when channels change.

    Its FiLM coefficients are film[:, offset : offset + 2·cout] (scale, then bias).
    """

    def __init__(self, cin: int, cout: int, *, kernel_size: int, n_groups: int, offset: int):
        super().__init__()
        self.block0 = ConvBlock(cin, cout, kernel_size, n_groups)
        self.block1 = ConvBlock(cout, cout, kernel_size, n_groups)
        self.residual = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()
        self.offset, self.cout = offset, cout

    @property
    def film_dim(self) -> int:
        return 2 * self.cout

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        o, c = self.offset, self.cout           # film is (B, F, 1): slices broadcast on time
        scale, bias = film[:, o:o + c], film[:, o + c:o + 2 * c]
        h = torch.addcmul(bias, self.block0(x), scale)
        return self.block1(h) + self.residual(x)


class UNetTrunk(nn.Module):
    """The convolutional part: x (B, channels=action_dim, horizon), film (B, film_dim)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        dims = [cfg.action_dim, *cfg.down_dims]
        levels = list(zip(dims[:-1], dims[1:]))
        kw = {"kernel_size": cfg.kernel_size, "n_groups": cfg.n_groups}
        self.film_dim = 0

        def block(cin, cout):
            b = ResidualBlock(cin, cout, offset=self.film_dim, **kw)
            self.film_dim += b.film_dim
            return b

        self.down = nn.ModuleList()
        for i, (cin, cout) in enumerate(levels):
            last = i == len(levels) - 1
            self.down.append(nn.ModuleList([
                block(cin, cout), block(cout, cout),
                nn.Conv1d(cout, cout, 3, stride=2, padding=1) if not last else nn.Identity()]))
        mid = dims[-1]
        self.mid = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up = nn.ModuleList()
        for cin, cout in reversed(levels[1:]):
            self.up.append(nn.ModuleList([
                block(2 * cout, cin), block(cin, cin),
                nn.ConvTranspose1d(cin, cin, 4, stride=2, padding=1)]))
        start = cfg.down_dims[0]
        self.final = nn.Sequential(ConvBlock(start, start, cfg.kernel_size, cfg.n_groups),
                                   nn.Conv1d(start, cfg.action_dim, 1))

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        # unsqueezed once here rather than twice in every block
        return unet_forward(self, x, film.unsqueeze(-1))


def unet_forward(trunk: nn.Module, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
    """The U-Net's data flow through `trunk`'s down, mid, up and final modules, with `film`
    already shaped to broadcast over x's trailing dimensions. Shared by UNetTrunk and
    policies/inference.py's CpuTrunk, which differ only in the layout of their tensors."""
    skips = []
    for res0, res1, down in trunk.down:
        x = res1(res0(x, film), film)
        skips.append(x)
        x = down(x)
    for res in trunk.mid:
        x = res(x, film)
    for res0, res1, up in trunk.up:
        x = torch.cat([x, skips.pop()], dim=1)
        x = up(res1(res0(x, film), film))
    return trunk.final(x)


class ConditionalUnet1D(nn.Module):
    """f(z, t, s): z (B, horizon, action_dim), t (B,) float, s (B, state_dim) → like z."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        if cfg.horizon % 4:
            raise ValueError(f"horizon {cfg.horizon}: the two down-samplings need a multiple of 4")
        self.cfg = cfg
        d = cfg.time_embed_dim
        self.time_embedding = nn.Sequential(SinusoidalEmbedding(d), nn.Linear(d, 4 * d),
                                            nn.Mish(), nn.Linear(4 * d, d))
        self.trunk = UNetTrunk(cfg)
        self.film = nn.Linear(d + cfg.state_dim, self.trunk.film_dim)

    # Mish acts elementwise, so film(mish([temb, s])) = W_t mish(temb) + W_s mish(s) + b:
    # a sampler caches the timestep part of its fixed schedule and adds the state part.
    def film_time_part(self, t: torch.Tensor) -> torch.Tensor:
        """t (S,) → (S, 1, F): W_t mish(temb(t)) + b."""
        d = self.cfg.time_embed_dim
        temb = F.mish(self.time_embedding(t))
        return F.linear(temb, self.film.weight[:, :d], self.film.bias)[:, None, :]

    def film_state_part(self, state: torch.Tensor) -> torch.Tensor:
        """state (B, C) → (B, F): W_s mish(s)."""
        d = self.cfg.time_embed_dim
        return F.linear(F.mish(state), self.film.weight[:, d:])

    def conditioning(self, t: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """FiLM coefficients for S timesteps and B states: t (S,), state (B, C) → (S, B, F)."""
        return self.film_time_part(t) + self.film_state_part(state)[None]

    def forward(self, sample: torch.Tensor, t: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        temb = self.time_embedding(t.expand(sample.shape[0]))
        film = self.film(F.mish(torch.cat([temb, state], dim=-1)))
        return self.trunk(sample.transpose(1, 2), film).transpose(1, 2)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
