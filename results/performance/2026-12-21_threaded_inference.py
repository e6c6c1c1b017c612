"""Latency of an inference run in a thread while the main thread runs Python (session 16).

What a paced run does (`sim --mode auto` with Meshcat: systems/policy_runner.py infers in a
background thread while the simulation's Python systems keep the interpreter busy). The
paper's network for one tag, flow:20 and ddpm:100 at batch 1, one torch thread; the main
thread runs a pure-Python loop meanwhile. "steps in Python": the sampler's steps as a Python
loop over the traced trunk (the code before session 16); "scripted": the whole sampler as
one TorchScript call (now). Alternating, ROUNDS times; prints the median ms of each, alone
and beside the busy main thread.

    python results/performance/2026-12-21_threaded_inference.py [ROUNDS]
"""
import json
import sys
import threading
import time

import numpy as np
import torch

from policies import features
from policies.config import ModelConfig, RunConfig
from policies.inference import Policy
from policies.model import ConditionalUnet1D
from policies.normalizer import Normalizer


def python_steps(policy):
    """The sampler as before: a Python loop of traced-trunk calls."""
    def sample(film, batch):
        shape = (batch, policy.action_dim, policy.horizon)
        return policy._plan.loop(policy._trunk(batch), film,
                                 *policy._plan.draw(shape, generator=policy.generator, device=policy.device))
    return sample


def timed(policy, state, busy: bool) -> float:
    box, stop = {}, threading.Event()

    def infer():
        t0 = time.perf_counter()
        policy.predict(state)
        box["ms"] = 1e3 * (time.perf_counter() - t0)
        stop.set()

    job = threading.Thread(target=infer)
    job.start()
    x = 0
    while busy and not stop.is_set():
        for i in range(200):   # Python work, as the simulation's systems do
            x += i * i
    job.join()
    return box["ms"]


def main(rounds: int = 5):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    mcfg = ModelConfig(state_dim=features.state_dim(1))
    model = ConditionalUnet1D(mcfg)
    state = np.random.default_rng(0).normal(size=mcfg.state_dim)
    out = {}
    for method, spec in (("flow", "flow:20"), ("ddpm", "ddpm:100")):
        cfg = RunConfig(method=method, task_name="bench", tag_ids=[0], model=mcfg)
        pols = {name: Policy(cfg, model, Normalizer.identity(mcfg.state_dim), sampler=spec, seed=0, threads=None)
                for name in ("steps in Python", "scripted")}
        pols["steps in Python"]._sample = python_steps(pols["steps in Python"])
        ms = {(n, b): [] for n in pols for b in (False, True)}
        for p in pols.values():
            for _ in range(3):
                p.predict(state)  # compile, warm up
        for _ in range(rounds):
            for n, p in pols.items():
                for busy in (False, True):
                    ms[(n, busy)].append(timed(p, state, busy))
        out[spec] = {f"{n}, {'beside busy Python' if b else 'alone'}": round(float(np.median(v)), 1)
                     for (n, b), v in ms.items()}
        print(json.dumps({spec: out[spec]}), flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 5)
