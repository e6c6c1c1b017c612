"""Every scenario YAML on disk loads with the project's loader and builds its station.

Parametrised over diagrams/scenarios/*.yaml as found, so a new task's YAML is covered without
editing this file. One station build takes about a second.
"""
import os
import pathlib
import time

import pytest

from diagrams.scenario import load_scenario
from diagrams.station import MakeStation, station_plant
from systems.robot_model import EFFECTORS, JOINTS

SCENARIOS = sorted((pathlib.Path(__file__).resolve().parents[1] / "diagrams" / "scenarios").glob("*.yaml"))
# The ports the controller side wires to (docs/architecture.md §Ports).
PORTS = ["robot.state_estimated", "contact_results", "sim.plant_positions",
         "head_camera.rgb_image", "head_camera.depth_image"] + \
        [f"{e}.wrench_measured" for e in EFFECTORS]


def test_there_are_scenarios():
    """Every task's own scenario is among them (a variant file may add more)."""
    from diagrams.tasks import task_names

    assert {p.stem for p in SCENARIOS} >= set(task_names())


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_scenario_loads_and_builds_its_station(path):
    scenario = load_scenario(filename=str(path))
    # load_scenario(task=...) finds a task's file by its name; <task>_<variant>.yaml is a variant
    assert path.stem == scenario.task or path.stem.startswith(scenario.task + "_")
    t0 = time.process_time()  # CPU, not wall: other jobs' load must not fail the test
    station = MakeStation(scenario)
    context = station.CreateDefaultContext()
    assert time.process_time() - t0 < 20.0  # ~1 s here; minutes would mean a broken scene
    plant = station_plant(station)
    robot = plant.GetModelInstanceByName("talos")
    assert all(plant.HasJointNamed(j, robot) for j in JOINTS)
    assert station.GetInputPort("robot.joint_position_command").size() == len(JOINTS)
    for name in PORTS:
        station.GetOutputPort(name)  # raises naming the port if it is missing
    q = station.GetOutputPort("sim.plant_positions").Eval(context)
    assert len(q) == plant.num_positions()
    # the robot starts standing: soles on the floor
    plant_context = plant.GetMyContextFromRoot(context)
    sole = plant.GetFrameByName("left_sole_link", robot).CalcPoseInWorld(plant_context)
    assert abs(sole.translation()[2]) < 1e-9


def test_the_disturbance_trial_is_the_dishwasher_scene_plus_its_pull():
    import dataclasses as dc

    from pydrake.common.yaml import yaml_dump_typed

    base = load_scenario(task="dishwasher")
    variant = load_scenario(filename=str(SCENARIOS[0].parent / "dishwasher_disturbance.yaml"))
    assert [d.joint for d in variant.disturbances] == ["dishwasher::upper_drawer_slide"]
    assert not base.disturbances
    assert yaml_dump_typed(dc.replace(variant, disturbances=[])) == yaml_dump_typed(base)
    recovery = load_scenario(filename=str(SCENARIOS[0].parent / "dishwasher_recovery.yaml"))
    (pull,), (trial_pull,) = recovery.disturbances, variant.disturbances
    assert yaml_dump_typed(dc.replace(recovery, disturbances=[])) == yaml_dump_typed(base)
    # the demonstrations' pulls come between 0.5 and 8 s, the trial's 3 s among them
    assert pull.after_closed_s < trial_pull.after_closed_s < pull.after_closed_max_s
    assert pull.closed_below < pull.reopen_to_min < pull.reopen_to == trial_pull.reopen_to
    assert dc.replace(pull, after_closed_s=trial_pull.after_closed_s, after_closed_max_s=None,
                      reopen_to_min=None) == trial_pull


def test_software_render_threads_sets_mesas_variable_unless_the_user_did(monkeypatch, tmp_path):
    import dataclasses as dc

    from common.errors import UserError
    from diagrams.camera import ApplySoftwareRenderThreads

    reach = load_scenario(task="reach")
    assert reach.software_render_threads == 0
    assert load_scenario(task="dishwasher").software_render_threads == 0  # a small window per tag
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    ApplySoftwareRenderThreads(dc.replace(reach, software_render_threads=None))
    assert "LP_NUM_THREADS" not in os.environ  # Mesa's default
    ApplySoftwareRenderThreads(reach)
    assert os.environ["LP_NUM_THREADS"] == "0"
    monkeypatch.setenv("LP_NUM_THREADS", "3")  # the user's choice wins
    ApplySoftwareRenderThreads(reach)
    assert os.environ["LP_NUM_THREADS"] == "3"
    bad = tmp_path / "bad.yaml"
    bad.write_text(SCENARIOS[0].parent.joinpath("reach.yaml").read_text() + "software_render_threads: -2\n")
    with pytest.raises(UserError, match="software_render_threads must be an integer >= 0 or null"):
        load_scenario(filename=str(bad))
