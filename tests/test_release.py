"""Freeing a closed loop that a run is done with (apps/simulator_tools.release_diagram)."""
import gc
import weakref

from pydrake.systems.analysis import Simulator

from apps.collect import demonstration_loop, episode_seed
from apps.simulator_tools import release_diagram
from diagrams.scenario import load_scenario
from diagrams.station import station_plant


def _simulated_loop(seed: int):
    scenario = load_scenario(task="reach")
    scenario.random_seed = seed
    loop = demonstration_loop(scenario, seed)
    simulator = Simulator(loop.diagram)
    simulator.AdvanceTo(0.2)
    return loop, loop.recorder.frames(simulator.get_context())


def test_a_released_loop_is_destroyed_and_the_next_loop_runs():
    """The diagram, its plant and a Python system's data are freed once released (Drake
    keeps a diagram holding Python systems otherwise), and a loop built after it in the same
    process simulates."""
    loop, _ = _simulated_loop(episode_seed(1, 0))
    diagram = weakref.ref(loop.diagram)
    plant = weakref.ref(station_plant(loop.parts.station))
    seiko = loop.diagram.GetSubsystemByName("seiko_retargeting")
    release_diagram(loop.diagram)
    del loop
    gc.collect()
    assert diagram() is None and plant() is None
    assert vars(seiko) == {}             # the shell its own callbacks keep holds nothing
    again, frames = _simulated_loop(episode_seed(1, 1))
    assert frames["timestamp"][-1] > 0.15
    release_diagram(again.diagram)
