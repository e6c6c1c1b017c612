"""TruePoses (systems/ground_truth.py) before and after its cache entry, in one process: a
reach station's body poses feed both versions (the old one loaded from a checkout of
86f7045, given as the first argument), and every truth output of each is evaluated once
per new plant state, as the recorder does at 100 Hz. Prints µs per state for each, and
checks that both give the same poses.

    git worktree add /tmp/before 86f7045
    python results/performance/2026-12-20_true_poses.py /tmp/before [STATES]
"""
import importlib.util
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
sys.path.insert(0, ROOT)
from pydrake.systems.framework import DiagramBuilder  # noqa: E402

from diagrams.loop_builder import ROBOT_TRUTH_FRAMES, _frame  # noqa: E402
from diagrams.scenario import load_scenario  # noqa: E402
from diagrams.station import MakeStation, station_plant  # noqa: E402
from diagrams.tasks import get_task  # noqa: E402
from systems.ground_truth import TruePoses  # noqa: E402


def main(before: str, states: int) -> None:
    spec = importlib.util.spec_from_file_location("ground_truth_before", os.path.join(before, "systems", "ground_truth.py"))
    old = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(old)
    scenario = load_scenario(task="reach")
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario))
    plant = station_plant(station)
    frames = dict(get_task(scenario.task).truth_frames) | ROBOT_TRUTH_FRAMES
    frames = {n: _frame(plant, s) for n, s in frames.items()}
    systems = {"before": builder.AddSystem(old.TruePoses(frames)), "after": builder.AddSystem(TruePoses(frames))}
    for sys_ in systems.values():
        builder.Connect(station.GetOutputPort("body_poses"), sys_.get_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    pc = plant.GetMyContextFromRoot(context)
    q0 = plant.GetPositions(pc)
    rng = np.random.default_rng(0)
    times = {k: [] for k in systems}
    for i in range(states):
        q = q0.copy()
        q[7:] += 0.01 * rng.normal(size=len(q) - 7)
        plant.SetPositions(pc, q)
        station.GetOutputPort("body_poses").Eval(station.GetMyContextFromRoot(context))  # the plant's own work, once
        got = {}
        for name, s in (systems.items() if i % 2 else reversed(systems.items())):
            sc = s.GetMyContextFromRoot(context)
            t0 = time.perf_counter()
            got[name] = [np.array(s.get_output_port(k).Eval(sc)) for k in range(s.num_output_ports())]
            times[name].append(time.perf_counter() - t0)
        assert all(np.array_equal(a, b) for a, b in zip(got["before"], got["after"]))
    print(json.dumps({"outputs": len(frames), "states": states,
                      **{f"{k}_us_per_state": round(1e6 * float(np.median(v)), 1) for k, v in times.items()}}))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 2000)
