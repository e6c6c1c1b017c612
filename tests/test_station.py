"""The station: every task's scene loads and Talos stands; scenarios randomise from a seed."""
import numpy as np
import pytest

from diagrams import metrics
from diagrams.scenario import TASKS, load_scenario
from diagrams.simulate import run_sim
from diagrams.station import MakeStation, SampleScene, station_plant


@pytest.mark.parametrize("task", TASKS)
def test_robot_stands_five_seconds(task):
    figures = run_sim(task=task, mode="stand", duration=5.0, meshcat=False)
    assert figures["fell"] is False
    assert figures["base_drift_m"] < 0.005
    assert figures["hydroelastic_contacts"] >= 2
    assert 0.98 <= figures["foot_force_over_weight"] <= 1.02


def test_station_exports_the_same_port_names_as_documented():
    station = MakeStation(load_scenario(task="reach"))
    inputs = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())}
    outputs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    assert "robot.joint_position_command" in inputs
    assert {"robot.state_estimated", "contact_results"} <= outputs
    assert station.GetInputPort("robot.joint_position_command").size() == 22


def test_randomisation_is_seeded_and_out_of_distribution_excludes_training_range():
    scenario = load_scenario(task="reach")
    a, b, c = (SampleScene(scenario, s)["reach_platforms"] for s in (1, 1, 2))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    inner = scenario.randomization[0].in_distribution
    scenario.distribution = "out"
    for seed in range(50):
        x = SampleScene(scenario, seed)["reach_platforms"]
        assert np.any((x < inner.min) | (x > inner.max))


def test_platform_moves_with_the_seed():
    scenario = load_scenario(task="reach")
    poses = []
    for seed in (3, 4):
        plant = station_plant(MakeStation(scenario, seed=seed))
        context = plant.CreateDefaultContext()
        poses.append(plant.GetFrameByName("left_top").CalcPoseInWorld(context).translation())
    assert np.linalg.norm(poses[0] - poses[1]) > 1e-3


def test_fall_and_drift_metrics():
    t = np.linspace(0, 1, 50)
    upright = np.tile([1.0, 0, 0, 0], (50, 1))
    standing = np.c_[0.001 * t, 0 * t, 1.0 + 0 * t]
    assert not metrics.fell(standing, upright)
    assert metrics.base_drift(standing) == pytest.approx(0.001)
    falling = standing.copy()
    falling[:, 2] -= 0.5 * t
    assert metrics.fell(falling, upright)
    tilted = upright.copy()
    tilted[-1] = [np.cos(np.radians(25)), np.sin(np.radians(25)), 0, 0]  # 50 deg about x
    assert metrics.fell(standing, tilted)


def test_overlap_distance_of_box_outlines():
    on = np.array([0.6, 0.0, 0.75, 1, 0, 0, 0])
    assert metrics.overlap_distance("tbox", on, on) == pytest.approx(0.0, abs=1e-9)
    far = on.copy()
    far[0] += 1.0
    assert metrics.overlap_distance("tbox", far, on) == pytest.approx(1.0)
    yaw = np.pi / 2
    turned = np.r_[on[:3], np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    assert 0.3 < metrics.overlap_distance("tbox", turned, on) < 1.0
    best = metrics.best_overlap_distance("tbox", np.stack([far, on, far]), on, stride=1)
    assert list(best) == pytest.approx([1.0, 0.0, 0.0])


def test_box_outlines_match_the_models():
    import re
    from systems.robot_model import MODELS_DIR
    for shape in ("tbox", "ubox"):
        sdf = open(f"{MODELS_DIR}/scenes/{shape}.sdf").read()
        boxes = re.findall(r'<collision name="\w+"><pose>([-\d. ]+)</pose><geometry><box><size>([-\d. ]+)</size>', sdf)
        got = sorted((float(p.split()[0]), float(p.split()[1]), float(s.split()[0]), float(s.split()[1])) for p, s in boxes)
        assert got == sorted(metrics.BOX_RECTANGLES[shape])
