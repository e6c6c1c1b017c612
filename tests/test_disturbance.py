"""The dishwasher's disturbance trial: a scripted pull reopens a closed drawer, once.

The pull's logic on hand-set plant states, the reopening metric on hand-made openings, the
pull in the real station (the drawer comes open to about `reopen_to`), and the errors of a
malformed disturbance.
"""
import dataclasses as dc
import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from diagrams.tasks import dishwasher
from common.errors import UserError
from common import random_streams
from diagrams.scenario import DrawerDisturbance as PullConfig, load_scenario, validate_disturbances
from systems.drawer_disturbance import DrawerDisturbance

PULL = {"q": 1, "v": 0, "closed_below": 0.012, "after_closed_s": 1.0, "reopen_to": 0.15,
        "duration_s": 0.5, "max_force": 40.0}


def _force_at(system, context, t, opening):
    context.SetTime(t)
    system.GetInputPort("plant.state").FixValue(context, [0.0, opening, 0.0])
    context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context).get_vector().value().copy())
    return system.GetOutputPort("applied_generalized_force").Eval(context)[0]


def test_a_drawer_closed_long_enough_is_pulled_once_toward_the_reopened_position():
    system = DrawerDisturbance(num_positions=2, num_velocities=1, pulls=[PULL])
    context = system.CreateDefaultContext()
    assert _force_at(system, context, 0.0, 0.20) == 0.0  # open: nothing
    assert _force_at(system, context, 0.5, 0.0) == 0.0  # closed from 0.5 s
    assert _force_at(system, context, 1.2, 0.0) == 0.0  # closed 0.7 s only
    assert not system.all_done(context)
    assert _force_at(system, context, 1.6, 0.0) == pytest.approx(40.0)  # the pull, capped
    assert not system.all_done(context)  # pulling: a trial is not decided yet
    assert system.GetOutputPort("disturbance.pull_started").Eval(context)[0] == pytest.approx(1.6)
    assert _force_at(system, context, 1.7, 0.149) == pytest.approx(400.0 * 0.001)
    assert _force_at(system, context, 2.2, 0.10) == 0.0  # let go after duration_s
    assert system.all_done(context)
    assert _force_at(system, context, 9.0, 0.0) == 0.0  # never again


def test_closing_again_restarts_the_wait():
    system = DrawerDisturbance(num_positions=2, num_velocities=1, pulls=[PULL])
    context = system.CreateDefaultContext()
    _force_at(system, context, 0.0, 0.0)
    _force_at(system, context, 0.8, 0.05)  # bounced open before the wait was over
    assert _force_at(system, context, 1.5, 0.0) == 0.0
    assert _force_at(system, context, 2.6, 0.0) > 0.0


def test_reopened_is_the_largest_opening_after_the_first_close():
    assert dishwasher.reopened(np.array([0.22, 0.1, 0.0, 0.0, 0.14, 0.05, 0.0])) == pytest.approx(0.14)
    assert dishwasher.reopened(np.array([0.22, 0.1, 0.05])) == 0.0  # never closed


def test_the_drawer_timeline_dates_the_close_the_pull_and_the_reclose():
    def pose(x, y=0.0):
        return np.r_[x, y, 0.5, 1.0, 0, 0, 0]

    up = [0.22, 0.10, 0.0, 0.0, 0.08, 0.15, 0.06, 0.004, 0.0]  # closed at 1 s, pulled, latched again at 3.5 s
    low = [0.22, 0.22, 0.22, 0.22, 0.22, 0.22, 0.10, 0.10, 0.0]
    frames = {"timestamp": np.arange(len(up), dtype=float)[:, None] * 0.5,
              "truth.cabinet.pose": np.stack([pose(0.55)] * len(up)),
              "truth.upper_drawer.pose": np.stack([pose(0.55 - u) for u in up]),
              "truth.lower_drawer.pose": np.stack([pose(0.55 - v) for v in low]),
              "truth.left_hand.pose": np.stack([pose(0.30)] * len(up)),
              "truth.right_hand.pose": np.stack([pose(0.55 - u) for u in up])}  # rides the drawer
    tl = dishwasher.drawer_timeline(frames)
    assert (tl["upper_closed_s"], tl["lower_closed_s"]) == (1.0, 4.0)
    assert (tl["upper_reopen_start_s"], tl["upper_reopen_peak_s"], tl["upper_reclosed_s"]) == (1.5, 2.5, 3.5)
    assert tl["left_hand_gap_at_reopen_m"] == pytest.approx(0.25)  # 25 cm in front of the face
    assert tl["right_hand_gap_at_reopen_m"] == pytest.approx(0.0)  # at the drawer when pulled
    assert tl["upper_drawer_open_trace_m"] == [0.22, 0.0, 0.08, 0.06, 0.0]  # at 0, 1, 2, 3, 4 s
    frames["truth.upper_drawer.pose"] = np.stack([pose(0.55 - u) for u in [0.22, 0.1, 0.0] + [0.0] * 6])
    tl = dishwasher.drawer_timeline(frames)
    assert tl["upper_reopen_start_s"] is None and "left_hand_gap_at_reopen_m" not in tl  # never pulled


def test_the_pull_reopens_the_stations_closed_drawer():
    from diagrams.station import MakeStation, station_plant
    from systems.robot_model import HALF_SITTING, JOINTS

    scenario = load_scenario(filename="diagrams/scenarios/dishwasher_disturbance.yaml")
    scenario.scene_joint_positions["dishwasher::upper_drawer_slide"] = 0.0
    scenario.disturbances[0].after_closed_s = 0.5
    station = MakeStation(scenario)
    plant = station_plant(station)
    simulator = Simulator(station)
    root = simulator.get_mutable_context()
    station.GetInputPort("robot.joint_position_command").FixValue(
        root, [HALF_SITTING.get(j, 0.0) for j in JOINTS])
    slide = plant.GetJointByName("upper_drawer_slide")
    plant_context = plant.GetMyContextFromRoot(root)
    simulator.AdvanceTo(0.4)
    assert slide.get_translation(plant_context) < 0.012
    simulator.AdvanceTo(3.0)
    assert slide.get_translation(plant_context) == pytest.approx(0.15, abs=0.03)
    assert station.GetOutputPort("sim.disturbance_pull_started").Eval(root)[0] == pytest.approx(0.5, abs=0.02)


def test_a_malformed_disturbance_names_its_field():
    with pytest.raises(UserError, match=r"disturbances\[0\]\.joint"):
        validate_disturbances([PullConfig(joint="upper_drawer_slide")])
    with pytest.raises(UserError, match=r"disturbances\[0\]\.max_force"):
        validate_disturbances([PullConfig(joint="dishwasher::upper_drawer_slide", max_force=-1.0)])
    from diagrams.station import MakeStation

    scenario = load_scenario(filename="diagrams/scenarios/dishwasher_disturbance.yaml")
    scenario.disturbances = [dc.replace(scenario.disturbances[0], joint="dishwasher::no_such_slide")]
    with pytest.raises(UserError, match="no joint 'dishwasher::no_such_slide'"):
        MakeStation(scenario)


def _pull_start(scenario) -> float:
    from diagrams.station import MakeStation, station_plant
    from systems.robot_model import HALF_SITTING, JOINTS

    station = MakeStation(scenario)
    simulator = Simulator(station)
    root = simulator.get_mutable_context()
    station.GetInputPort("robot.joint_position_command").FixValue(
        root, [HALF_SITTING.get(j, 0.0) for j in JOINTS])
    assert station_plant(station) is not None
    simulator.AdvanceTo(1.3)
    return float(station.GetOutputPort("sim.disturbance_pull_started").Eval(root)[0])


def test_a_drawn_wait_follows_the_episodes_disturbance_stream():
    """after_closed_max_s: the wait is drawn in [after_closed_s, max] from the seed's
    disturbance stream: the same seed pulls at the same time, another seed at another."""
    def scenario(seed):
        s = load_scenario(filename="diagrams/scenarios/dishwasher_disturbance.yaml")
        s.scene_joint_positions["dishwasher::upper_drawer_slide"] = 0.0
        s.disturbances[0].after_closed_s, s.disturbances[0].after_closed_max_s = 0.2, 1.0
        s.random_seed = seed
        return s
    starts = [_pull_start(scenario(seed)) for seed in (1, 1, 2)]
    assert starts[0] == starts[1] and starts[0] != starts[2]
    assert all(0.19 <= t <= 1.02 for t in starts), starts


def test_a_drawn_opening_reopens_the_drawer_to_it():
    """reopen_to_min: the opening is drawn in [reopen_to_min, reopen_to] from the seed's
    disturbance stream, after the wait: the pull takes the drawer there."""
    from diagrams.station import MakeStation, station_plant
    from systems.robot_model import HALF_SITTING, JOINTS

    def opened(seed):
        s = load_scenario(filename="diagrams/scenarios/dishwasher_disturbance.yaml")
        s.scene_joint_positions["dishwasher::upper_drawer_slide"] = 0.0
        s.disturbances[0].after_closed_s, s.disturbances[0].reopen_to_min = 0.3, 0.03
        s.random_seed = seed
        station = MakeStation(s)
        simulator = Simulator(station)
        root = simulator.get_mutable_context()
        station.GetInputPort("robot.joint_position_command").FixValue(root, [HALF_SITTING.get(j, 0.0) for j in JOINTS])
        simulator.AdvanceTo(2.5)
        slide = station_plant(station).GetJointByName("upper_drawer_slide")
        return slide.get_translation(station_plant(station).GetMyContextFromRoot(root))

    rng = random_streams.generator(1, random_streams.DISTURBANCE)
    drawn = rng.uniform(0.03, 0.15)   # the stream's first draw: there is no wait range
    assert opened(1) == pytest.approx(drawn, abs=0.02)
    assert abs(opened(2) - opened(1)) > 0.005


def test_an_opening_range_outside_the_drawers_travel_is_refused():
    with pytest.raises(UserError, match=r"disturbances\[0\]\.reopen_to_min 0.2: expected .* at most reopen_to \(0.15\)"):
        validate_disturbances([PullConfig(joint="dishwasher::upper_drawer_slide", reopen_to_min=0.2)])
    with pytest.raises(UserError, match=r"reopen_to_min 0.001: expected .* above closed_below"):
        validate_disturbances([PullConfig(joint="dishwasher::upper_drawer_slide", reopen_to_min=0.001)])


def test_a_wait_range_below_its_minimum_is_refused():
    with pytest.raises(UserError, match=r"disturbances\[0\]\.after_closed_max_s 1.0: expected .* ≥ after_closed_s \(3.0\)"):
        validate_disturbances([PullConfig(joint="dishwasher::upper_drawer_slide", after_closed_max_s=1.0)])


@pytest.mark.slow
def test_a_disturbance_trial_records_when_its_pull_began(tmp_path):
    """An evaluation on a scenario that scripts a pull says in each record whether the pull
    came (here the trial ends before any drawer closes: it never did); the summary then
    counts that trial apart instead of reading an undisturbed trial as one."""
    from apps.evaluate import evaluate

    s = evaluate(task="dishwasher", policy="models/policies/dishwasher_flow", trials=1, seed_base=5,
                 out=str(tmp_path / "eval"), max_duration=0.3,
                 scenario="diagrams/scenarios/dishwasher_disturbance.yaml")
    rec = [json.loads(line) for line in (tmp_path / "eval" / "trials.jsonl").read_text().splitlines()][-1]
    assert rec["error"] is None and rec["pulls_started_s"] == [None]
    assert (s["pull_came"], s["pull_never_came"]) == (0, 1)
