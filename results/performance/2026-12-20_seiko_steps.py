"""Where a SEIKO retargeting tick goes, step by step, in the reach demonstration loop.

    python results/performance/2026-12-20_seiko_steps.py [SECONDS]

Wraps the steps of `SeikoRetargetingQP` (and the QP solver, the state's copy, the two
systems' updates) with wall-clock timers, simulates the reach demonstrator's loop (seed 1)
for SECONDS (default 8) and prints each step's µs per tick and share of `advance` (the
tick's own compute; the kinematics are computed in the system's cache entry, outside it,
and `SeikoState.copy` is Drake cloning the abstract state, outside both). A timer costs
~1 µs, so the absolute figures are a little high; the shares are the point.
"""
import collections
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import systems.seiko_controller as sc  # noqa: E402
import systems.seiko_qp as sq  # noqa: E402
import systems.seiko_retargeting as sr  # noqa: E402

TOTALS = collections.defaultdict(lambda: [0.0, 0])
STEPS = ("advance", "kinematics", "_take_pose_commands", "_take_contact_commands", "_switch_contact",
         "_filter_free_hands", "_solve", "joint_torques", "_torque_rows", "refresh_dtau_groups", "_costs",
         "_constraints", "_equilibrium_rows", "_bounds", "_solve_scaled", "_integrate")


def timed(cls, name):
    f = getattr(cls, name)

    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return f(*args, **kwargs)
        finally:
            total = TOTALS[f"{cls.__name__}.{name}"]
            total[0] += time.perf_counter() - t
            total[1] += 1
    setattr(cls, name, wrapper)


for step in STEPS:
    timed(sr.SeikoRetargetingQP, step)
timed(sq.SeikoQpSolver, "solve")
timed(sr.SeikoState, "copy")
timed(sr.SeikoRetargeting, "_update")
timed(sc.SeikoController, "_update")

from pydrake.systems.analysis import Simulator  # noqa: E402

from diagrams.collect import demonstration_loop, episode_seed  # noqa: E402
from diagrams.scenario import load_scenario  # noqa: E402

seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 8.0
scenario = load_scenario(task="reach")
scenario.random_seed = seed = episode_seed(1, 0)
loop = demonstration_loop(scenario, seed)
simulator = Simulator(loop.diagram)
simulator.Initialize()
simulator.AdvanceTo(seconds)
ticks = TOTALS["SeikoRetargetingQP.advance"][1]
advance = TOTALS["SeikoRetargetingQP.advance"][0]
print(f"{ticks} ticks in {seconds} simulated s, load average {os.getloadavg()[0]:.2f}")
for name, (t, n) in sorted(TOTALS.items(), key=lambda kv: -kv[1][0]):
    print(f"{1e6 * t / ticks:8.1f} µs/tick {100 * t / advance:6.1f} % of advance  {n / ticks:4.2f} calls/tick  {name}")
