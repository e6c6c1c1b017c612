"""Memory kept per closed loop built and dropped in one process (session 16).

Builds the reach evaluation trial's loop for seeds 500-507 one after another, simulates
0.1 s of each, drops it and collects garbage, and prints the process's resident memory and
the count of objects the garbage collector tracks after each: pydrake keeps every diagram
holding Python systems alive (RobotLocomotion/drake#22515), so both grow per loop. Why the
worker pools replace a worker after common/pool.py's LOOPS_PER_WORKER loops.

    python results/performance/2026-12-21_loop_leak.py
"""
import gc

from pydrake.systems.analysis import Simulator

from diagrams import evaluate as E


def rss_mb() -> float:
    return int(open("/proc/self/statm").read().split()[1]) * 4096 / 1e6


E._policy("models/policies/reach_flow", None)
for i in range(8):
    loop = E.trial_loop(task="reach", policy="models/policies/reach_flow", sampler=None,
                        distribution="in", seed=500 + i, horizon=20.0)
    sim = Simulator(loop.diagram)
    sim.Initialize()
    sim.AdvanceTo(0.1)
    del sim, loop
    gc.collect()
    print(f"loop {i}: resident {rss_mb():.0f} MB, {len(gc.get_objects())} objects tracked")
