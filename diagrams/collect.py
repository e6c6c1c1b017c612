"""`run.py collect`: demonstrations by the scripted demonstrator, recorded as a dataset.

Each episode: a fresh scene drawn from episode_seed(seed, e), the demonstrator driving SEIKO
through the operator's interface, every signal logged at 100 Hz, the episode appended to the
LeRobot v3 dataset with its scenario and seed. Episodes run in worker processes when asked;
the parent process alone writes, one episode at a time, so the dataset is never half-written.

`--episodes N --seed S` asks for the N episodes of seed S in the dataset: those whose seed
the dataset already records are not run again, so rerunning a command after a crash finishes
its job without recording an episode twice, and another --seed adds its own N.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
import sys
import time

import numpy as np
from pydrake.common.yaml import yaml_dump_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus
from tqdm import tqdm

from common.errors import UserError
from common.io import check_output_dir
from common import metrics
from diagrams.commanders import velocity_commander
from diagrams.loop_builder import build_loop
from diagrams.scenario import load_scenario, tag_ids
from diagrams.tasks import get_task

log = logging.getLogger("collect")

# Recorded columns that the dataset's policy schema already declares.
POLICY_COLUMNS_PREFIXES = ("left_hand.pose_command", "right_hand.pose_command",
                           "right_hand.contact_command", "right_hand.tau")


def episode_seed(seed: int, episode: int) -> int:
    """The scene seed of episode `episode` of `--seed seed` (what the dataset records)."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def missing_episodes(seed: int, episodes: int, recorded_seeds) -> list[int]:
    """Indices e < episodes of `--seed seed` whose episode the dataset does not hold yet."""
    recorded = {int(s) for s in recorded_seeds}
    return [e for e in range(episodes) if episode_seed(seed, e) not in recorded]


def demonstration_loop(scenario, seed: int):
    """The closed loop of the task's scripted demonstrator (what an episode records)."""
    source = get_task(scenario.task).demonstrator_source(scenario, seed)
    return build_loop(scenario, seed=seed, add_commander=velocity_commander(source))


def run_episode(task: str, seed: int, distribution: str = "in", scenario_file=None) -> dict:
    """One demonstration; returns its frames, scenario YAML and figures."""
    scenario = load_scenario(task=task, filename=scenario_file)
    scenario.random_seed = seed
    scenario.distribution = distribution
    loop = demonstration_loop(scenario, seed)
    simulator = Simulator(loop.diagram)
    root = simulator.get_mutable_context()
    stop_when_done(simulator, loop)
    wall0 = time.perf_counter()
    simulator.AdvanceTo(scenario.simulation_duration)
    wall = time.perf_counter() - wall0
    frames = loop.recorder.frames(root)
    figures = {"fell": metrics.fell_recorded(frames), "sim_s": float(root.get_time()), "wall_s": wall}
    figures.update(get_task(task).outcome(frames))
    return {"frames": frames, "scenario_yaml": yaml_dump_typed(scenario), "seed": seed, "figures": figures}


def stop_when_done(simulator, loop) -> None:
    """End the simulation when the commander says its episode is over."""
    done = loop.commands.done
    if done is None:
        return
    system = done.get_system()
    context = system.GetMyContextFromRoot(simulator.get_context())
    simulator.set_monitor(lambda c: EventStatus.ReachedTermination(system, "episode done")
                          if done.Eval(context)[0] > 0.5 else EventStatus.DidNothing())


def _worker(args):
    return run_episode(*args)


def _extra_features(frames: dict, tag_list) -> dict:
    policy = set(POLICY_COLUMNS_PREFIXES) | {f"tag_{t}.pose" for t in tag_list} | {f"tag_{t}.tau" for t in tag_list}
    return {name: ((a.shape[1],), None, "float64" if name.startswith(("robot.", "sim.")) else "float32")
            for name, a in frames.items() if name not in policy and name != "timestamp"}


def _recorded_seeds(out: str, task: str, tags) -> list[int]:
    """Seeds of the episodes `out` holds, in order; fails before simulating anything when
    `out` holds another task's dataset, damaged metadata or other files."""
    from policies.dataset import INFO_PATH, DatasetReader, is_empty_dataset_dir

    if os.path.isfile(os.path.join(out, INFO_PATH)):
        ds = DatasetReader(out)
        if ds.task_name != task or ds.tag_ids != list(tags):
            raise UserError(f"--out {out!r} holds a dataset of task {ds.task_name!r} with tags "
                            f"{ds.tag_ids}: expected task {task!r} with tags {list(tags)} "
                            "(nothing was written)")
        return [int(ds.episode_meta(i)["seed"]) for i in range(ds.num_episodes)]
    if not is_empty_dataset_dir(out):
        raise UserError(f"--out {out!r} is a non-empty directory without a dataset: expected a new "
                        "or an existing dataset directory (nothing was written)")
    return []


def collect(*, task: str, episodes: int, out: str, seed: int = 0, workers: int = 1) -> dict:
    """Record the episodes of `--seed seed` that the dataset `out` lacks; returns figures of
    the episodes recorded now and the dataset's episode count."""
    from policies.dataset import DatasetWriter

    scenario = load_scenario(task=task)
    spec = get_task(task)
    spec.require_demonstrator()
    if episodes < 1:
        raise UserError(f"--episodes must be ≥ 1, got {episodes}")
    if workers < 1:
        raise UserError(f"--workers must be ≥ 1, got {workers}")
    if not 0 <= seed < 2**32:
        raise UserError(f"--seed: expected a seed in 0..{2**32 - 1}, got {seed}")
    check_output_dir(out, "--out")
    tags = tag_ids(scenario)
    recorded = _recorded_seeds(out, task, tags)
    todo = missing_episodes(seed, episodes, recorded)
    if len(todo) < episodes:
        log.info("%s already holds %d of the %d episodes of --seed %d; recording the other %d",
                 out, episodes - len(todo), episodes, seed, len(todo))
    jobs = [(task, episode_seed(seed, e)) for e in todo]
    writer = None
    results = []
    wall0 = time.perf_counter()
    bar = tqdm(total=len(jobs), desc=f"collect {task}", unit="episode", file=sys.stderr,
               disable=not sys.stderr.isatty())
    pool = mp.get_context("spawn").Pool(workers) if workers > 1 else None
    try:
        it = pool.imap(_worker, jobs) if pool else map(_worker, jobs)
        for ep in it:
            if writer is None:  # the schema is known once the first episode has run
                writer = DatasetWriter(out, task_name=task, tag_ids=tags,
                                       extra_features=_extra_features(ep["frames"], tags))
            index = writer.add_episode(ep["frames"], scenario_yaml=ep["scenario_yaml"],
                                       seed=ep["seed"])
            results.append(ep["figures"] | {"sim_s": len(ep["frames"]["timestamp"]) * 0.01})
            log.info("dataset episode %d (seed %d): %s", index, ep["seed"],
                     ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                               for k, v in ep["figures"].items()))
            bar.update(1)
    finally:
        bar.close()
        if pool:
            pool.close()
            pool.join()
    wall = time.perf_counter() - wall0
    figs = {"episodes": len(results), "already_recorded": episodes - len(todo),
            "dataset_episodes": len(_recorded_seeds(out, task, tags)),
            "total_s": round(sum(r["sim_s"] for r in results), 2),
            "fell_count": sum(r["fell"] for r in results),
            "sim_s_per_wall_s": round(sum(r["sim_s"] for r in results) / wall, 3), "out": out}
    if not results:
        return figs
    figs["success_fraction"] = round(float(np.mean([r["success"] for r in results])), 3)
    return figs | spec.summary(results)
