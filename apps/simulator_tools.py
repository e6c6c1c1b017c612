"""Helpers every runner shares: Meshcat, advancing a Simulator, the HTML replay, and freeing a
loop that is done."""
from __future__ import annotations

import sys
import time

import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, LeafSystem
from tqdm import tqdm

PROGRESS_STEP = 0.1  # s of simulated time per progress-bar tick
PACING_TOLERANCE = 0.95  # a paced run this close to its rate kept up with it
# pydrake's link between a diagram and the Python objects of its systems (pydrake internal)
_PEERS = "_pydrake_internal_ref_cycle_peers"


# A view from the front and the robot's left, framing the robot and the table, platforms or
# cabinet before it, the right-hand side (where the reach's platforms are) in the open
# (Meshcat's default looks at the robot from its side).
VIEW_CAMERA = (1.7, 1.5, 1.45)
VIEW_TARGET = (0.25, -0.1, 0.75)


def make_meshcat() -> Meshcat:
    """Drake's Meshcat, bound to localhost only (Drake's default is every interface)."""
    meshcat = Meshcat(MeshcatParams(host="localhost"))
    meshcat.SetCameraPose(camera_in_world=np.array(VIEW_CAMERA), target_in_world=np.array(VIEW_TARGET))
    # Meshcat's own grid and axes are no part of the scene: the floor is drawn by its model
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    return meshcat


def save_recording(meshcat: Meshcat, path: str) -> None:
    """Ends Meshcat's recording and writes it as a self-contained HTML replay to `path`."""
    meshcat.StopRecording()
    meshcat.PublishRecording()
    with open(path, "w") as f:
        f.write(meshcat.StaticHtml())


def simulate_for(simulator: Simulator, duration: float, *, realtime=None, desc="sim",
                 meshcat=None, live: bool = False, record_html=None) -> float:
    """Advances `duration` simulated seconds with a progress bar. A live or `record_html`
    run is recorded in Meshcat: published on the page at the end (its playback controls
    replay it) and written to `record_html` if asked. Returns the wall-clock seconds of the
    simulation itself."""
    if realtime:
        simulator.set_target_realtime_rate(realtime)
    simulator.Initialize()
    record = meshcat is not None and (live or bool(record_html))
    if record:
        meshcat.StartRecording(set_visualizations_while_recording=live)
    t0, wall0 = simulator.get_context().get_time(), time.perf_counter()
    steps = max(1, int(np.ceil(duration / PROGRESS_STEP)))
    # the bar counts simulated seconds, so its rate is the real-time factor ("sim s/s")
    with tqdm(total=round(duration, 2), desc=desc, unit="sim s", file=sys.stderr, disable=not sys.stderr.isatty(),
              bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}, {rate_fmt}]") as bar:
        for k in range(1, steps + 1):
            target = min(duration, k * PROGRESS_STEP)
            simulator.AdvanceTo(target)
            bar.update(round(target - bar.n, 6))
    wall = time.perf_counter() - wall0
    if realtime:
        report_pacing(simulator.get_context().get_time() - t0, wall, realtime=realtime)
    if record_html:
        save_recording(meshcat, record_html)
    elif record:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    return wall


def report_pacing(sim_s: float, wall_s: float, *, realtime: float) -> float:
    """Says on stderr the real-time factor a paced run reached; one below the asked rate
    (the machine could not keep up, so the pacing did not bind) is said as such. Returns it."""
    achieved = sim_s / wall_s if wall_s > 0 else float("inf")
    behind = achieved < PACING_TOLERANCE * realtime
    note = f", behind the asked {realtime:g}x: the simulation is slower than real time here" if behind else ""
    print(f"real-time factor {achieved:.3f} (paced at {realtime:g}x{note})", file=sys.stderr, flush=True)
    return achieved


def serve_replay(meshcat: Meshcat) -> None:
    """Keeps the page up, with the recorded run under its playback controls, until Ctrl-C."""
    print(f"Meshcat: the run is over; replay it at {meshcat.web_url()} (Animations > play). "
          "Ctrl-C exits.", file=sys.stderr, flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass


def release_diagram(diagram: Diagram) -> None:
    """Frees a closed loop that a run is done with: its plant, SceneGraph, render engine and
    the data its Python systems hold (docs/performance.md §Building and freeing a loop).

    Drake 1.51 never frees a diagram that holds a Python system. The diagram and the Python
    objects of its systems are peers, and the C++ diagram holds its Python systems by
    references that the garbage collector cannot see. A Python system whose ports and events
    call its own methods also keeps itself alive through them. Every reach loop built and
    dropped kept 21.5 MB.

    This cuts the peer links, so the C++ diagram is destroyed, and empties the Python
    systems of this project that their own callbacks keep. What stays is their empty shells
    and what Drake holds for them (~3.5 MB per reach loop).
    Call it only once nothing will touch the diagram again: after its Simulator, contexts and
    ports are dropped. Evaluating any of them afterwards is undefined (a crash)."""
    systems = [diagram]
    for system in systems:
        if isinstance(system, Diagram):
            systems.extend(system.GetSystems())
    for system in systems:
        attrs = getattr(system, "__dict__", None)
        if attrs is None:
            continue
        attrs.pop(_PEERS, None)
        if isinstance(system, LeafSystem) and not type(system).__module__.startswith("pydrake"):
            attrs.clear()
