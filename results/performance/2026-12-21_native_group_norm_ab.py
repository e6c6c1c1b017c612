"""A/B: the CPU trunk's GroupNorms through F.group_norm (as policies/inference.py runs them)
against torch.native_group_norm with explicit shapes, both traced and frozen, called in
alternation in one process; CPU ms per trunk call (batch 1, one thread). Not adopted
(docs/performance.md §Session 19). Run from the repository root."""
import time

import numpy as np
import torch
from torch import nn

from policies import features
from policies.config import ModelConfig
from policies.inference import CpuTrunk, _traced
from policies.model import ConditionalUnet1D


class NativeGroupNorm(nn.Module):
    def __init__(self, gn: nn.GroupNorm):
        super().__init__()
        self.weight, self.bias = gn.weight, gn.bias
        self.groups, self.channels, self.eps = gn.num_groups, gn.num_channels, gn.eps

    def forward(self, x):
        return torch.native_group_norm(x.contiguous(), self.weight, self.bias, x.shape[0],
                                       self.channels, x.shape[-1], self.groups, self.eps)[0]


def swap(module: nn.Module) -> None:
    for name, child in module.named_children():
        if isinstance(child, nn.GroupNorm):
            setattr(module, name, NativeGroupNorm(child))
        else:
            swap(child)


def main(calls: int = 2000) -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = ConditionalUnet1D(ModelConfig(state_dim=features.state_dim(1))).eval().requires_grad_(False)
    x, film = torch.randn(1, 13, 32), torch.randn(1, model.trunk.film_dim)
    a = _traced(CpuTrunk(model.trunk).eval(), (x, film))
    trunk = CpuTrunk(model.trunk).eval()
    swap(trunk)
    b = _traced(trunk, (x, film))
    with torch.inference_mode():
        print("max |a - b|", float((a(x, film) - b(x, film)).abs().max()))
        times = {"group_norm": [], "native_group_norm": []}
        for r in range(calls):
            order = (("group_norm", a), ("native_group_norm", b))
            for name, f in order if r % 2 else order[::-1]:
                c = time.process_time()
                f(x, film)
                times[name].append(time.process_time() - c)
    for name, t in times.items():
        print(f"{name}: CPU ms per trunk call, median {1e3 * np.median(t[100:]):.4f}")


if __name__ == "__main__":
    main()
