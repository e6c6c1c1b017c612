"""Wall seconds to build and initialise one evaluation trial's closed loop (session 16).

Builds the reach trial of seeds 500-504 one after another in one process, as a worker of
`run.py eval` does (the policy loaded once), and prints each build's wall time; the first
includes the process's one-time costs. Run it in two trees to compare them, alternating:

    for i in 1 2; do (cd OLD && PYTHONPATH=$PWD python NEW/results/performance/2026-12-21_trial_build.py before)
                     python results/performance/2026-12-21_trial_build.py after; done
"""
import sys
import time

from pydrake.systems.analysis import Simulator

from diagrams import evaluate as E

E._policy("models/policies/reach_flow", None)
walls = []
for seed in range(500, 505):
    t0 = time.perf_counter()
    loop = E.trial_loop(task="reach", policy="models/policies/reach_flow", sampler=None,
                        distribution="in", seed=seed, horizon=20.0)
    Simulator(loop.diagram).Initialize()
    walls.append(time.perf_counter() - t0)
print(sys.argv[1] if len(sys.argv) > 1 else "", "build + initialise, s:", [round(w, 2) for w in walls])
