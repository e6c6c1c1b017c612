"""`run.py replay`: watch a recorded episode again in Meshcat (or as an HTML replay).

The episode's own scenario and seed rebuild its scene; the recorded plant positions
(`sim.plant_q`, every joint and free body of the station's plant) are played back at the
recorded rate. Nothing is simulated.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np
from pydrake.common.yaml import yaml_load_typed
from pydrake.multibody.plant import AddMultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.visualization import ApplyVisualizationConfig

from apps.simulator_tools import make_meshcat, save_recording
from common.errors import UserError
from common.io import check_output_file
from diagrams.robot_plant import ApplyRobot, MakeParser
from diagrams.scenario import Scenario
from diagrams.station import ApplySceneDirectives, SampleScene


def replay(*, dataset: str, episode: int = 0, record_html: str | None = None, meshcat: bool = True,
           realtime: float = 1.0) -> dict:
    from policies.dataset import DatasetReader  # pyarrow only

    if not os.path.isdir(dataset):
        raise UserError(f"dataset directory {dataset!r} not found")
    if record_html:
        check_output_file(record_html, "--record-html")
    ds = DatasetReader(dataset)
    if not 0 <= episode < ds.num_episodes:
        raise UserError(f"--episode {episode}: the dataset has episodes 0..{ds.num_episodes - 1}")
    meta = ds.episode_meta(episode)
    frames = ds.episode(episode, columns=["timestamp", "sim.plant_q"])
    try:
        scenario = yaml_load_typed(schema=Scenario, data=meta["scenario_yaml"])
    except (RuntimeError, ValueError, TypeError) as e:   # Drake's YAML errors
        raise UserError(f"dataset '{dataset}': episode {episode}'s scenario_yaml is not a "
                        f"scenario ({' '.join(str(e).split())})") from None

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(scenario.plant_config, builder)
    parser = MakeParser(plant)
    ApplyRobot(scenario, plant, parser)
    ApplySceneDirectives(scenario, plant, parser, SampleScene(scenario, int(meta["seed"])))
    plant.Finalize()
    q = np.asarray(frames["sim.plant_q"], float)
    if q.shape[1] != plant.num_positions():
        raise UserError(f"episode {episode}: recorded plant positions have {q.shape[1]} values, "
                        f"its scenario's plant has {plant.num_positions()}")
    # Meshcat serves the live view and records the HTML replay; without either nothing is
    # drawn (ApplyVisualizationConfig would start a server of its own when given none)
    mc = make_meshcat() if (meshcat or record_html) else None
    if meshcat:
        print(f"Meshcat: {mc.web_url()}", file=sys.stderr)
    if mc is not None:
        ApplyVisualizationConfig(scenario.visualization, builder, meshcat=mc)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    if record_html:
        mc.StartRecording(set_visualizations_while_recording=meshcat)
    t = np.asarray(frames["timestamp"], float)
    wall0 = time.perf_counter()
    for k in range(len(t)):
        context.SetTime(t[k])
        plant.SetPositions(plant_context, q[k])
        diagram.ForcedPublish(context)
        if meshcat and not record_html and realtime:
            time.sleep(max(0.0, (t[k] - t[0]) / realtime - (time.perf_counter() - wall0)))
    if record_html:
        save_recording(mc, record_html)
    return {"episode": episode, "frames": len(t), "duration_s": round(float(t[-1] - t[0]), 2),
            **({"record_html": record_html} if record_html else {})}
