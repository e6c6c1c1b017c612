"""A/B: policies/inference.py's _Conv._short as it was before session 19 (shapes read, so
the traced graph holds size/NumToTensor/mul/Int ops for each call) against the shape-free
version it has now (flatten + matmul), both traced and frozen as Policy does, called in
alternation in one process; CPU ms per trunk call (one network evaluation, batch 1, one
thread). Run from the repository root: python results/performance/2026-12-21_short_conv_shapes_ab.py
"""
import time

import numpy as np
import torch
import torch.nn.functional as F

from policies import features, inference
from policies.config import ModelConfig
from policies.inference import CpuTrunk, _traced
from policies.model import ConditionalUnet1D


def short_before(self, x, k, s, p):
    cols = F.pad(x, (p, p)).unfold(3, k, s)
    b, n = cols.shape[0], cols.shape[3]
    rows = cols.permute(0, 2, 3, 1, 4).reshape(b * n, -1)
    out = torch.addmm(self.bias, rows, self.weight_t)
    return out.view(b, 1, n, -1).permute(0, 3, 1, 2)


def main(calls: int = 2000) -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    mcfg = ModelConfig(state_dim=features.state_dim(1))
    model = ConditionalUnet1D(mcfg).eval().requires_grad_(False)
    x, film = torch.randn(1, 13, 32), torch.randn(1, model.trunk.film_dim)
    after = _traced(CpuTrunk(model.trunk).eval(), (x, film))
    now = inference._Conv._short
    inference._Conv._short = short_before
    before = _traced(CpuTrunk(model.trunk).eval(), (x, film))
    inference._Conv._short = now
    with torch.inference_mode():
        print("max |before - after|", float((before(x, film) - after(x, film)).abs().max()))
        print("graph nodes, before / after", len(list(before.graph.nodes())),
              len(list(after.graph.nodes())))
        times = {"before": [], "after": []}
        for r in range(calls):
            order = (("before", before), ("after", after))
            for name, f in order if r % 2 else order[::-1]:
                c = time.process_time()
                f(x, film)
                times[name].append(time.process_time() - c)
    for name, t in times.items():
        t = np.array(t[100:])
        print(f"{name}: CPU ms per trunk call, median {1e3 * np.median(t):.4f}, mean {1e3 * t.mean():.4f}")


if __name__ == "__main__":
    main()
