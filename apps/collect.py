"""`run.py collect`: demonstrations by the scripted demonstrator, recorded as a dataset.

Each episode: a fresh scene drawn from episode_seed(seed, e), the demonstrator driving SEIKO
through the operator's interface, every signal logged at 100 Hz, the episode appended to the
LeRobot v3 dataset with its scenario and seed. Episodes run in worker processes when asked;
the parent process alone writes, one episode at a time, so the dataset is never half-written.

`--episodes N --seed S` asks for the N episodes of seed S in the dataset: those whose seed
the dataset already records are not run again, so rerunning a command after a crash finishes
its job without recording an episode twice, and another --seed adds its own N.

`--record-camera` adds the head camera's full colour frames (a CameraFrameRecorder at the
camera's rate, only then in the diagram) as the video feature `observation.images.head`
(docs/architecture.md §Data); a dataset holds video in every episode or in none.
"""
from __future__ import annotations

import logging
import os
import sys
import time

import numpy as np
from pydrake.common.yaml import yaml_dump_typed
from pydrake.multibody.parsing import GetScopedFrameByName
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus
from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from apps.simulator_tools import release_diagram
from common import random_streams, signals
from common.errors import UserError
from common.io import check_output_dir
from common import metrics
from common.pool import map_loops
from diagrams.camera import head_camera_config
from diagrams.commanders import velocity_commander
from diagrams.loop_builder import build_loop
from diagrams.scenario import load_scenario, tag_ids
from diagrams.station import SampleScene, station_plant
from diagrams.tasks import get_task
from policies import features
from systems.camera_frame_recorder import CameraFrameRecorder

log = logging.getLogger("collect")

# Recorded columns that the dataset's policy schema already declares.
POLICY_COLUMNS = tuple([signals.pose_command(h) for h in features.EFFECTORS]
                      + [c for e in features.CONTACT_EFFECTORS for c in (signals.contact_command(e), signals.tau(e))])
CAMERA_VIDEO = "observation.images.head"   # the head camera's video feature (LeRobot's naming)
CAMERA_RECORDER = "head_camera_recorder"   # its recorder's system name


def episode_seed(seed: int, episode: int) -> int:
    """The seed of episode `episode` of `--seed seed` (what the dataset records; its scene
    and its demonstrator draw from their own streams of it, common/random_streams.py)."""
    return random_streams.episode_seed(seed, episode, source="collect")


def missing_episodes(seed: int, episodes: int, recorded_seeds) -> list[int]:
    """Indices e < episodes of `--seed seed` whose episode the dataset does not hold yet."""
    recorded = {int(s) for s in recorded_seeds}
    return [e for e in range(episodes) if episode_seed(seed, e) not in recorded]


def AddCameraFrameRecorder(builder, *, station, scenario) -> CameraFrameRecorder:
    """The recorder of the head camera's full colour frames at the camera's rate, mounted and
    rendered as the station's head camera (diagrams/camera.py), fed by its query_object."""
    config = head_camera_config(scenario)
    color_camera, _ = config.MakeCameras()
    plant = station_plant(station)
    frame = GetScopedFrameByName(plant, config.X_PB.base_frame)   # the station checked it
    X_PB = frame.GetFixedPoseInBodyFrame() @ config.X_PB.GetDeterministicValue()
    recorder = builder.AddNamedSystem(CAMERA_RECORDER, CameraFrameRecorder(
        plant.GetBodyFrameIdOrThrow(frame.body().index()), X_PB, color_camera,
        period=1.0 / config.fps))
    builder.Connect(station.GetOutputPort("query_object"), recorder.GetInputPort("query_object"))
    return recorder


def with_camera_recorder(add_commander):
    """`add_commander` (diagrams/commanders.py) plus the camera frame recorder, so a loop
    built with it records the video feature (`camera_frames`)."""
    def add(builder, parts):
        commands = add_commander(builder, parts)
        AddCameraFrameRecorder(builder, station=parts.station, scenario=parts.scenario)
        return commands
    return add


def camera_frames(loop, root_context) -> tuple:
    """(times, images) the loop's camera frame recorder holds in `root_context`."""
    recorder = loop.diagram.GetSubsystemByName(CAMERA_RECORDER)
    return recorder.frames(recorder.GetMyContextFromRoot(root_context))


def demonstration_commander(scenario, seed: int):
    """The add_commander (diagrams/commanders.py) of the task's scripted demonstrator."""
    return velocity_commander(get_task(scenario.task).demonstrator_source(scenario, seed))


def demonstration_loop(scenario, seed: int, *, record_camera: bool = False):
    """The closed loop of the task's scripted demonstrator (what an episode records)."""
    add = demonstration_commander(scenario, seed)
    return build_loop(scenario, seed=seed, add_commander=with_camera_recorder(add) if record_camera else add)


def run_episode(task: str, seed: int, distribution: str = "in", scenario_file=None, *,
                record_camera: bool = False, duration: float | None = None) -> dict:
    """One demonstration; returns its frames, scenario YAML and figures (and with
    `record_camera`, "camera": the head camera's (times, images)). `duration` caps the
    episode below the scenario's simulation_duration (its scenario YAML records the cap)."""
    scenario = load_scenario(task=task, filename=scenario_file)
    scenario.random_seed = seed
    scenario.distribution = distribution
    if duration is not None:
        scenario.simulation_duration = min(scenario.simulation_duration, float(duration))
    loop = demonstration_loop(scenario, seed, record_camera=record_camera)
    try:
        episode = _simulate_episode(loop, scenario, record_camera=record_camera)
    finally:
        release_diagram(loop.diagram)   # a worker records many episodes: free each one's loop
    episode["figures"].update(get_task(task).outcome(episode["frames"]))
    scene = {k: np.ravel(v).tolist() for k, v in SampleScene(scenario, seed).items()}
    return episode | {"scenario_yaml": yaml_dump_typed(scenario), "seed": seed, "scene": scene}


def _simulate_episode(loop, scenario, *, record_camera: bool) -> dict:
    """Simulates a demonstration loop: its frames (copies: they outlive the loop), figures and
    camera frames."""
    simulator = Simulator(loop.diagram)
    root = simulator.get_mutable_context()
    stop_when_done(simulator, loop)
    wall0 = time.perf_counter()
    simulator.AdvanceTo(scenario.simulation_duration)
    wall = time.perf_counter() - wall0
    frames = loop.recorder.frames(root)
    episode = {"frames": frames, "figures": {"fell": metrics.fell_recorded(frames), "sim_s": float(root.get_time()),
                                             "wall_s": wall}}
    if record_camera:
        episode["camera"] = camera_frames(loop, root)
    return episode


def successful_episodes(dataset: str) -> list[int]:
    """The dataset's episodes that succeeded without a fall, scored again from their recorded
    columns by the task's own outcome (a person keeps the takes that worked; the scripted
    demonstrator's failures stay in the dataset, and `train --successful-only` skips them)."""
    from policies.dataset import DatasetReader

    ds = DatasetReader(dataset)
    outcome = get_task(ds.task_name).outcome
    keep = []
    for i in range(ds.num_episodes):
        frames = ds.episode(i)
        if outcome(frames)["success"] and not metrics.fell_recorded(frames):
            keep.append(i)
    if not keep:
        raise UserError(f"--successful-only: no episode of dataset {dataset!r} succeeded")
    return keep


def dataset_outcomes(dataset: str) -> list[dict]:
    """Every episode of the dataset scored again from its recorded columns by the task's own
    outcome, with its seed and its scene's draws (from the scenario the episode stored)."""
    from pydrake.common.yaml import yaml_load_typed

    from diagrams.scenario import Scenario
    from diagrams.station import SampleScene
    from policies.dataset import DatasetReader

    ds = DatasetReader(dataset)
    outcome = get_task(ds.task_name).outcome
    records = []
    for i in range(ds.num_episodes):
        meta = ds.episode_meta(i)
        frames = ds.episode(i)
        scenario = yaml_load_typed(schema=Scenario, data=meta["scenario_yaml"])
        scene = {k: np.ravel(v).tolist() for k, v in SampleScene(scenario, int(meta["seed"])).items()}
        records.append(outcome(frames) | {"fell": metrics.fell_recorded(frames),
                                          "seed": int(meta["seed"]), "scene": scene})
    return records


def dataset_summary(dataset: str) -> dict:
    """The dataset's figures over all its episodes: count, success fraction and the task's
    own summary (for the reach, its modes overall and by quartile of the platforms' offset)."""
    from policies.dataset import DatasetReader

    try:
        records = dataset_outcomes(dataset)
    except KeyError as e:   # episodes without the ground truth the task's rule reads (synthetic)
        return {"episodes": DatasetReader(dataset).num_episodes, "scored": False,
                "why_not_scored": f"the episodes lack the recorded signal {e}"}
    if not records:
        return {"episodes": 0}
    summary = get_task(DatasetReader(dataset).task_name).summary
    return {"episodes": len(records),
            "success_fraction": round(float(np.mean([r["success"] for r in records])), 3),
            **summary(records)}


def stop_when_done(simulator, loop) -> None:
    """End the simulation when the commander says its episode is over."""
    done = loop.commands.done
    if done is None:
        return
    system = done.get_system()
    context = system.GetMyContextFromRoot(simulator.get_context())
    simulator.set_monitor(lambda c: EventStatus.ReachedTermination(system, "episode done")
                          if done.Eval(context)[0] > 0.5 else EventStatus.DidNothing())


def _worker(job):
    args, options = job     # options only when asked for, so `run_episode(task, seed)` stays the plain call
    return run_episode(*args, **options)


def extra_features(frames: dict, tag_list) -> dict:
    policy = set(POLICY_COLUMNS) | {signals.tag_pose(t) for t in tag_list} | {signals.tag_tau(t) for t in tag_list}
    return {name: ((a.shape[1],), None, "float64" if name.startswith(("robot.", "sim.")) else "float32")
            for name, a in frames.items() if name not in policy and name != "timestamp"}


def recorded_seeds(out: str, task: str, tags, videos=None) -> list[int]:
    """Seeds of the episodes `out` holds, in order; fails before simulating anything when
    `out` holds another task's dataset, one with other videos (`videos`: the expected video
    features, None: not checked), damaged metadata or other files."""
    from policies.dataset import INFO_PATH, DatasetReader, is_empty_dataset_dir

    if os.path.isfile(os.path.join(out, INFO_PATH)):
        ds = DatasetReader(out)
        ds.verify()     # the metadata alone would let a damaged dataset pass for complete
        if ds.task_name != task or ds.tag_ids != list(tags):
            raise UserError(f"--out {out!r} holds a dataset of task {ds.task_name!r} with tags "
                            f"{ds.tag_ids}: expected task {task!r} with tags {list(tags)} "
                            "(nothing was written)")
        if videos is not None and sorted(ds.video_keys) != sorted(videos):
            flag = "with --record-camera" if ds.video_keys else "without --record-camera"
            raise UserError(f"--out {out!r} holds a dataset with video features "
                            f"{ds.video_keys or 'none'}, this collect records "
                            f"{list(videos) or 'none'}: append to it {flag}, or choose another "
                            "--out (nothing was written)")
        return [int(ds.episode_meta(i)["seed"]) for i in range(ds.num_episodes)]
    if not is_empty_dataset_dir(out):
        raise UserError(f"--out {out!r} is a non-empty directory without a dataset: expected a new "
                        "or an existing dataset directory (nothing was written)")
    return []


def _check_arguments(*, episodes: int, workers: int, seed: int, duration, record_camera: bool) -> None:
    if episodes < 1:
        raise UserError(f"--episodes must be ≥ 1, got {episodes}")
    if workers < 1:
        raise UserError(f"--workers must be ≥ 1, got {workers}")
    if not 0 <= seed < 2**32:
        raise UserError(f"--seed: expected a seed in 0..{2**32 - 1}, got {seed}")
    if duration is not None and not (np.isfinite(duration) and duration > 0):
        raise UserError(f"--duration: expected a finite number of seconds > 0, got {duration}")
    if record_camera:
        from policies.dataset.video import require_av

        require_av("--record-camera")


def camera_videos(scenario, record_camera: bool) -> dict:
    """The dataset's video features: the head camera's (height, width) with --record-camera."""
    if not record_camera:
        return {}
    config = head_camera_config(scenario)
    return {CAMERA_VIDEO: (config.height, config.width)}


def collect(*, task: str, episodes: int, out: str, seed: int = 0, workers: int = 1,
            record_camera: bool = False, duration: float | None = None,
            scenario_file: str | None = None) -> dict:
    """Record the episodes of `--seed seed` that the dataset `out` lacks; returns figures of
    the episodes recorded now and the dataset's episode count. `record_camera` adds the head
    camera's video; `duration` caps each episode's simulated seconds (quick looks, tests);
    `scenario_file` is a variant of the task's scenario (each episode stores the scenario it
    ran, so a dataset may mix variants and a reader can tell them apart)."""
    from policies.dataset import DatasetWriter

    scenario = load_scenario(task=task, filename=scenario_file)
    spec = get_task(task)
    spec.require_demonstrator()
    _check_arguments(episodes=episodes, workers=workers, seed=seed, duration=duration,
                     record_camera=record_camera)
    check_output_dir(out, "--out")
    tags = tag_ids(scenario)
    videos = camera_videos(scenario, record_camera)
    recorded = recorded_seeds(out, task, tags, videos)
    todo = missing_episodes(seed, episodes, recorded)
    if len(todo) < episodes:
        log.info("%s already holds %d of the %d episodes of --seed %d; recording the other %d",
                 out, episodes - len(todo), episodes, seed, len(todo))
    options = {k: v for k, v in (("record_camera", record_camera), ("duration", duration),
                                 ("scenario_file", scenario_file)) if v}
    jobs = [((task, episode_seed(seed, e)), options) for e in todo]
    writer = None
    results, scenes = [], []
    wall0 = time.perf_counter()
    # in simulated seconds (each episode's at most the scenario's duration), so the rate
    # reads as the collection's simulated seconds per wall second
    bar = tqdm(total=round(len(jobs) * scenario.simulation_duration, 1), desc=f"collect {task}",
               unit="sim s", file=sys.stderr, disable=not sys.stderr.isatty(),
               bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}<{remaining}, {rate_fmt}]")
    loops = map_loops(_worker, jobs, workers=workers)
    with logging_redirect_tqdm():   # log lines print above the bar, never over it
        try:
            for ep in loops:
                if writer is None:  # the schema is known once the first episode has run
                    writer = DatasetWriter(out, task_name=task, tag_ids=tags, videos=videos,
                                           extra_features=extra_features(ep["frames"], tags))
                index = writer.add_episode(ep["frames"], scenario_yaml=ep["scenario_yaml"], seed=ep["seed"],
                                           videos={CAMERA_VIDEO: ep["camera"]} if videos else None)
                sim_s = len(ep["frames"]["timestamp"]) * 0.01
                bar.update(min(sim_s, bar.total - bar.n))
                if index is None:
                    log.info("episode of seed %d: recorded meanwhile by another process; kept that one", ep["seed"])
                    continue
                results.append(ep["figures"] | {"sim_s": sim_s})
                scenes.append(ep.get("scene"))
                log.info("dataset episode %d (seed %d): %s", index, ep["seed"],
                         ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                                   for k, v in ep["figures"].items()))
        finally:
            loops.close()  # a stop or an error ends the workers; what was written stays
            bar.close()
    wall = time.perf_counter() - wall0
    figs = {"episodes": len(results), "already_recorded": episodes - len(todo),
            "dataset_episodes": len(recorded_seeds(out, task, tags)),
            "total_sim_s": round(sum(r["sim_s"] for r in results), 2),
            "fell_count": sum(r["fell"] for r in results),
            "sim_s_per_wall_s": round(sum(r["sim_s"] for r in results) / wall, 3), "out": out}
    if results:
        figs["success_fraction"] = round(float(np.mean([r["success"] for r in results])), 3)
        figs |= spec.summary([r if ep_scene is None else r | {"scene": ep_scene}
                              for r, ep_scene in zip(results, scenes)])
    whole = dataset_summary(out)
    for k, v in whole.items():
        if k != "episodes" and (k.startswith("mode") or k == "success_fraction"):
            log.info("dataset %s: %s %s", out, k, v)
    return figs | {"dataset": whole}
