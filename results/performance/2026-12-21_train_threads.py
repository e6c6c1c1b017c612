"""Training steps per second with one or two torch threads (session 16).

The paper's network for one tag at batch 64, flow-matching loss, backward and a fused AdamW
step, as policies/train.py runs them, for SECONDS of wall time with THREADS torch threads
(OMP_WAIT_POLICY=PASSIVE as train.py sets it). Prints the steps done and the median ms of a
step. Run it alone and two at once to compare one process of two threads with two processes
of one:

    python results/performance/2026-12-21_train_threads.py 2 20
    python results/performance/2026-12-21_train_threads.py 1 20
    python results/performance/2026-12-21_train_threads.py 1 20 & python results/performance/2026-12-21_train_threads.py 1 20; wait
"""
import os
import sys
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
from policies import features  # noqa: E402
from policies.config import ModelConfig, RunConfig  # noqa: E402
from policies.methods import make_method  # noqa: E402
from policies.model import ConditionalUnet1D  # noqa: E402


def main(threads: int, seconds: float) -> None:
    torch.set_num_threads(threads)
    mcfg = ModelConfig(state_dim=features.state_dim(1))
    method = make_method(RunConfig(method="flow", task_name="bench", tag_ids=[0], model=mcfg))
    gen = torch.Generator().manual_seed(0)
    s = torch.randn(64, mcfg.state_dim, generator=gen)
    a = torch.randn(64, mcfg.horizon, mcfg.action_dim, generator=gen)
    model = ConditionalUnet1D(mcfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, fused=True)
    steps, end = [], time.time() + seconds
    while time.time() < end:
        t0 = time.perf_counter()
        loss = method.loss(model, s, a, generator=gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        steps.append(time.perf_counter() - t0)
    print(f"threads {threads}: {len(steps)} steps in {seconds:g} s, median {1e3 * np.median(steps[3:]):.1f} ms a step")


if __name__ == "__main__":
    main(int(sys.argv[1]), float(sys.argv[2]))
