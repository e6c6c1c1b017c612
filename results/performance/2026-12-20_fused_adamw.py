"""A training step at batch 64 with AdamW's default (foreach) and fused implementations,
alternating step by step in one process (so the machine's drift reaches both alike): the
paper's network for one tag, flow-matching loss, backward, optimizer step and EMA update,
as policies/train.py runs them. Prints the median ms of the whole step and of the
optimizer step alone for each.

    python results/performance/2026-12-20_fused_adamw.py [STEPS]
"""
import json
import os
import sys
import time

import numpy as np
import torch

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
sys.path.insert(0, ROOT)
from policies import features  # noqa: E402
from policies.config import ModelConfig, RunConfig  # noqa: E402
from policies.methods import make_method  # noqa: E402
from policies.model import ConditionalUnet1D  # noqa: E402
from policies.train import EMA  # noqa: E402


def main(steps: int) -> None:
    mcfg = ModelConfig(state_dim=features.state_dim(1))
    cfg = RunConfig(method="flow", task_name="bench", tag_ids=[0], model=mcfg)
    method = make_method(cfg)
    gen = torch.Generator().manual_seed(0)
    s = torch.randn(64, mcfg.state_dim, generator=gen)
    a = torch.randn(64, mcfg.horizon, mcfg.action_dim, generator=gen)
    rigs = {}
    for name, fused in (("foreach", False), ("fused", True)):
        torch.manual_seed(0)
        model = ConditionalUnet1D(mcfg)
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6, fused=fused)
        rigs[name] = (model, opt, EMA(model, power=0.75, max_decay=0.9999), {"step": [], "opt": []})
    for i in range(steps + 5):
        for name, (model, opt, ema, t) in rigs.items():
            t0 = time.perf_counter()
            loss = method.loss(model, s, a, generator=gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            t1 = time.perf_counter()
            opt.step()
            t2 = time.perf_counter()
            ema.update(model)
            t3 = time.perf_counter()
            if i >= 5:
                t["step"].append(t3 - t0)
                t["opt"].append(t2 - t1)
    print(json.dumps({name: {"step_ms_median": round(1e3 * float(np.median(t["step"])), 2),
                             "optimizer_ms_median": round(1e3 * float(np.median(t["opt"])), 2)}
                      for name, (_, _, _, t) in rigs.items()} | {"steps": steps, "threads": torch.get_num_threads()}))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100)
