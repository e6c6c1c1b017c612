"""`python run.py bench policy`: inference speed of every sampler of every method at the
paper's step counts (policies/methods: flow:20, ddpm:100, ddim:20, supervised; paper Table of
§IV-A), as figures `<kind><steps>_ms_median` (wall time) and `<kind><steps>_cpu_ms_median`
(the process's CPU time, which other jobs' load does not inflate).

A random-initialised network of the paper's size for one tag (state 30, action 13), batch 1,
`threads` torch threads, full Policy.predict calls (numpy in and out, normalisation and
checks included), median over `runs` calls after `warmup` calls. The paper's figures are
C++ on an i9-9880H: flow 20 steps 35 ± 4 ms, DDPM 100 steps 178 ± 12 ms, DDIM 20 steps
39 ± 4 ms, supervised 3 ± 1 ms.
"""
from __future__ import annotations

import time

import numpy as np
import torch

from policies import features
from policies.config import ModelConfig, RunConfig
from policies.inference import Policy
from policies.methods import paper_samplers
from policies.model import ConditionalUnet1D, count_parameters
from policies.normalizer import Normalizer


def bench_policy(*, threads: int = 1, runs: int = 50, warmup: int = 10, seed: int = 0) -> dict:
    if threads < 1:
        from common.errors import UserError
        raise UserError(f"--threads {threads}: expected a positive integer")
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(seed)
        mcfg = ModelConfig(state_dim=features.state_dim(1))
        model = ConditionalUnet1D(mcfg)
        state = np.random.default_rng(seed).normal(size=mcfg.state_dim)
        figures = {"params": count_parameters(model)}
        for method, spec in paper_samplers():
            key = spec.replace(":", "") + "_ms_median"      # e.g. flow20_ms_median
            cfg = RunConfig(method=method, task_name="bench", tag_ids=[0], model=mcfg)
            policy = Policy(cfg, model, Normalizer.identity(mcfg.state_dim), sampler=spec,
                            seed=seed, threads=None)
            for _ in range(warmup):
                policy.predict(state)
            times, cpu = [], []
            for _ in range(runs):
                t0, c0 = time.perf_counter(), time.process_time()
                policy.predict(state)
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            figures[key] = round(1e3 * float(np.median(times)), 3)
            # CPU time too: unlike wall time, other jobs' load does not add to it
            figures[key.replace("_ms_median", "_cpu_ms_median")] = round(1e3 * float(np.median(cpu)), 3)
        figures.update({"threads": threads, "runs": runs, "batch": 1,
                        "torch": torch.__version__})
        return figures
    finally:
        torch.set_num_threads(before)
