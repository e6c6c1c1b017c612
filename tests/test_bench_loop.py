"""`bench loop`'s replayed plant: the loop's joint commands fed to the plant alone repeat the
loop's motion exactly, and only with the commands at the steps that read them."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from apps import bench_loop
from apps.collect import episode_seed
from diagrams.loop_builder import build_stand
from diagrams.scenario import load_scenario


def test_command_trajectory_holds_each_sample_from_half_a_tick_before_it():
    times = np.array([0.0, 0.008, 0.008, 0.016])  # a repeated sample (a forced publish) is dropped
    values = np.array([[1.0, 2.0, 2.0, 3.0]])
    traj = bench_loop.command_trajectory(times, values, 0.008)
    assert [traj.value(t)[0, 0] for t in (0.0, 0.0039, 0.0041, 0.008, 0.016, 0.5)] == [1, 1, 2, 2, 3, 3]


@pytest.mark.slow
def test_the_replayed_plant_repeats_the_loop():
    scenario = load_scenario(task="reach")
    seed = episode_seed(1, 0)
    scenario.random_seed = seed
    loop, sink, tick = bench_loop.logged_demonstration_loop(scenario, seed)
    simulator = Simulator(loop.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(1.0)
    log = sink.FindLog(simulator.get_context())
    x_loop = bench_loop._robot_state(loop.diagram, simulator.get_context())

    def replayed(times):
        diagram, _ = build_stand(scenario, seed=seed,
                                 command_replay=bench_loop.command_trajectory(times, log.data(), tick))
        replay = Simulator(diagram)
        replay.Initialize()
        replay.AdvanceTo(1.0)
        return bench_loop._robot_state(diagram, replay.get_context())

    assert np.array_equal(replayed(log.sample_times()), x_loop)
    # the commands one tick late: the motion is another (the check can fail)
    assert np.abs(replayed(log.sample_times() + tick) - x_loop).max() > 1e-6
