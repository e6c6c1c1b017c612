"""torch.compile (Inductor) of the policy's trunk against the frozen TorchScript trunk that
policies/inference.py runs, batch 1, one thread: compile time, largest difference from eager,
and the median wall ms per call of eager, TorchScript and Inductor in three rounds.
CPPW=1 turns on Inductor's C++ wrapper, FRZ=1 its freezing; TORCHINDUCTOR_CACHE_DIR sets
where it caches its kernels. Run from the repository root (needs a C++ compiler)."""
import os
import time

import numpy as np
import torch
import torch._inductor.config as inductor_config

from policies import features
from policies.config import ModelConfig
from policies.inference import CpuTrunk, _traced
from policies.model import ConditionalUnet1D


def bench(f, x, film, n=300):
    with torch.inference_mode():
        for _ in range(30):
            f(x, film)
        ts = []
        for _ in range(n):
            t = time.perf_counter()
            f(x, film)
            ts.append(time.perf_counter() - t)
    return 1e3 * np.median(ts)


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = ConditionalUnet1D(ModelConfig(state_dim=features.state_dim(1))).eval().requires_grad_(False)
    x, film = torch.randn(1, 13, 32), torch.randn(1, model.trunk.film_dim)
    jit = _traced(CpuTrunk(model.trunk).eval(), (x, film))
    inductor_config.cpp_wrapper = os.environ.get("CPPW") == "1"
    inductor_config.freezing = os.environ.get("FRZ") == "1"
    t0 = time.time()
    comp = torch.compile(model.trunk, fullgraph=True, dynamic=False)
    with torch.inference_mode():
        comp(x, film)
        print("compile s", round(time.time() - t0, 1))
        print("max |inductor - eager|", float((comp(x, film) - model.trunk(x, film)).abs().max()))
    for _ in range(3):
        print("eager %.3f  torchscript %.3f  inductor %.3f ms" % (
            bench(model.trunk, x, film), bench(jit, x, film), bench(comp, x, film)))


if __name__ == "__main__":
    main()
