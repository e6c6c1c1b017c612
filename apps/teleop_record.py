"""`run.py sim --mode teleop|shared --record DIR`: teleoperated demonstrations appended to
the dataset `run.py collect` writes (docs/architecture.md §Data flow, §Data).

A session is a run of scenes. Each scene is a fresh draw of the task's scene (seed
`teleop_seed(seed, k)`, a stream apart from collect's so collect's resume never takes a human
episode for a scripted one, skipping the seeds the dataset holds) and its closed loop: the
operator's commander (apps/sim.py) plus an `episode_control` (systems/episode_control.py)
reading the episode buttons. The operator starts an episode, then ends it (saved) or
discards it; either closes the scene and the next one is drawn.

An episode is the recorder's frames from its start to its end (timestamps from 0), the
columns collect writes: the same recorder (diagrams/loop_builder.build_loop) and the same
schema function (apps/collect.extra_features), so human and scripted demonstrations mix
in one dataset; in shared mode the policy's own signals are left out. Only "end" writes,
through DatasetWriter.add_episode (atomic, docs/policies.md §Dataset layout); a discard, a
quit, Ctrl-C or the run's end with an episode open writes nothing, the frames are dropped.
"""
from __future__ import annotations

import dataclasses as dc
import math
import sys

import numpy as np
from pydrake.common.yaml import yaml_dump_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from apps.collect import (CAMERA_VIDEO, camera_frames, camera_videos, extra_features, recorded_seeds,
                          with_camera_recorder)
from apps.simulator_tools import release_diagram
from common import random_streams
from diagrams.commanders import velocity_signals
from diagrams.loop_builder import build_loop
from diagrams.scenario import tag_ids
from systems.episode_control import EVENTS, EpisodeControl

# Event -> (Meshcat button label, the key bound to it), docs in README §Record demonstrations.
EPISODE_BUTTONS = {"start": ("Start episode (G)", "KeyG"),
                   "end": ("End and save episode (E)", "KeyE"),
                   "discard": ("Discard episode (X)", "KeyX"),
                   "quit": ("Quit the session (Q)", "KeyQ")}
CHUNK_S = 0.1      # s simulated between two looks at the session's budget


def meshcat_episode_presses(meshcat):
    """Adds the episode buttons (and keys) to the page; returns their reader for
    EpisodeControl: a callable giving {event: presses so far}."""
    for label, key in EPISODE_BUTTONS.values():
        meshcat.AddButton(label, key)
    return lambda: {e: meshcat.GetButtonClicks(label) for e, (label, _) in EPISODE_BUTTONS.items()}


def teleop_seed(seed: int, k: int) -> int:
    """The scene seed of the k-th scene of a session of --seed `seed`."""
    return random_streams.episode_seed(seed, k, source="teleop")


def say(message: str) -> None:
    """One terminal line per event (stderr: stdout stays the figures)."""
    print(f"teleop: {message}", file=sys.stderr, flush=True)


@dc.dataclass
class Session:
    """What the session is and has done so far."""

    scenario: object
    commander: object        # add_commander(builder, parts) of apps/sim.py
    presses: object          # the episode buttons' reader (meshcat_episode_presses)
    out: str
    budget_s: float          # simulated seconds left (inf: until quit or Ctrl-C)
    realtime: float | None
    meshcat: object = None   # where the scenes are drawn (None: headless)
    record_camera: bool = False  # also the head camera's video (collect --record-camera)
    writer: object = None
    saved: int = 0
    discarded: int = 0
    sim_s: float = 0.0
    over: bool = False


def demonstration_columns(loop) -> list:
    """The recorded signals an episode holds: every one of collect's (a velocity commander's
    loop), i.e. without a policy's own signals in shared mode."""
    policy_only = set(loop.commands.record) - set(velocity_signals())
    return [n for n in loop.recorder.names if n not in policy_only]


def _writer(session: Session, loop):
    """The dataset writer, made before the operator starts: an existing dataset of another
    task, tags or schema is refused here (UserError), before any episode is driven."""
    from policies.dataset import DatasetWriter

    sizes = loop.recorder.sizes()
    zeros = {n: np.zeros((1, sizes[n])) for n in demonstration_columns(loop)}
    tags = tag_ids(session.scenario)
    return DatasetWriter(session.out, task_name=session.scenario.task, tag_ids=tags,
                         videos=camera_videos(session.scenario, session.record_camera),
                         extra_features=extra_features(zeros, tags))


def _scene(session: Session, seed: int):
    """The closed loop of one scene, with its episode control."""
    scenario = dc.replace(session.scenario, random_seed=seed)

    def add(builder, parts):
        commands = session.commander(builder, parts)
        control = builder.AddNamedSystem("episode_control", EpisodeControl(session.presses))
        commands.systems["episode_control"] = control
        return commands

    add = with_camera_recorder(add) if session.record_camera else add
    return scenario, build_loop(scenario, seed=seed, add_commander=add, meshcat=session.meshcat)


def _save(session: Session, loop, root, scenario, seed: int, t0: float, t1: float) -> None:
    frames = loop.recorder.frames(root)
    t = frames["timestamp"]
    keep = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    episode = {n: frames[n][keep] for n in demonstration_columns(loop)}
    episode["timestamp"] = t[keep] - t[keep][0]
    videos = {CAMERA_VIDEO: _episode_camera(camera_frames(loop, root), t0, t1)} if session.record_camera else None
    index = session.writer.add_episode(episode, scenario_yaml=yaml_dump_typed(scenario), seed=seed,
                                       videos=videos)
    if index is None:   # another process recorded this scene's seed meanwhile
        say(f"episode not saved: {session.out} already holds an episode of scene seed {seed}")
        return
    session.saved += 1
    say(f"episode {index} saved: {int(keep.sum())} frames ({t1 - t0:.2f} s), scene seed {seed}, "
        f"in {session.out}")


def _episode_camera(camera, t0: float, t1: float) -> tuple:
    """The camera frames of the episode [t0, t1], times from t0: the first is the image
    that was latest at t0 (the video holds each image until the next, docs/architecture.md
    §Data)."""
    times, images = camera
    times = np.asarray(times)
    first = max(0, int(np.searchsorted(times, t0 + 1e-9)) - 1)
    last = int(np.searchsorted(times, t1 + 1e-9))
    return np.maximum(times[first:last] - t0, 0.0), images[first:last]


def _on_event(session: Session, event: str, t: float, opened: float | None, save) -> bool:
    """Acts on one episode event; returns whether the scene is over."""
    if event == "start":
        say(f"episode started at t = {t:.2f} s: E ends and saves it, X discards it")
        return False
    if event == "end":
        save(opened, t)
        return True
    if event == "discard":
        session.discarded += 1
        say(f"episode discarded after {t - opened:.2f} s: nothing written")
        return True
    session.over = True
    if opened is not None:
        session.discarded += 1
    say("quit" + (": the open episode is discarded, nothing written" if opened is not None else ""))
    return True


def _run_scene(session: Session, k: int, seed: int) -> None:
    """Simulates one scene until its episode is saved or discarded, the quit, or the end of
    the session's budget; Ctrl-C ends the session, dropping an open episode."""
    scenario, loop = _scene(session, seed)
    try:
        _drive_scene(session, k, seed, scenario, loop)
    finally:
        release_diagram(loop.diagram)   # a session runs many scenes: free each one's loop


def _drive_scene(session: Session, k: int, seed: int, scenario, loop) -> None:
    if session.writer is None:
        session.writer = _writer(session, loop)
    control = loop.commands.systems["episode_control"]
    simulator = Simulator(loop.diagram)
    if session.realtime:
        simulator.set_target_realtime_rate(session.realtime)
    root = simulator.get_context()
    cc = control.GetMyContextFromRoot(root)
    value = lambda name: float(control.GetOutputPort(f"episode.{name}").Eval(cc)[0])
    handled = [0.0]     # events acted on: the monitor stops the simulation at each new one
    simulator.set_monitor(lambda c: EventStatus.ReachedTermination(control, "episode event")
                          if value("events") > handled[0] else EventStatus.DidNothing())
    simulator.Initialize()
    say(f"scene {k} (seed {seed}) ready: G starts an episode, Q quits")
    opened, done = None, False
    save = lambda t0, t1: _save(session, loop, root, scenario, seed, t0, t1)
    try:
        while not done and root.get_time() < session.budget_s - 1e-9:
            simulator.AdvanceTo(min(session.budget_s, root.get_time() + CHUNK_S))
            if value("events") > handled[0]:
                handled[0] = value("events")
                event, t = EVENTS[int(value("last_event"))], value("last_event_time")
                done = _on_event(session, event, t, opened, save)
                opened = t if event == "start" else None
    except KeyboardInterrupt:
        session.over = True
        say("interrupted" + (": the open episode is discarded, nothing written" if opened is not None else ""))
        session.discarded += opened is not None
        opened = None
    session.sim_s += root.get_time()
    session.budget_s -= root.get_time()
    if opened is not None:      # the run's end with an episode open
        session.discarded += 1
        say("the run ended with an episode open: it is discarded, nothing written")


def record_teleop(*, scenario, commander, out: str, seed: int, presses, duration: float | None = None,
                  realtime: float | None = None, mode: str = "teleop", meshcat=None,
                  record_camera: bool = False) -> dict:
    """Runs a recording session (module docstring); returns its figures.

    commander: add_commander(builder, parts) of the operator's mode; presses: the episode
    buttons' reader (meshcat_episode_presses, or a synthetic one); duration: simulated
    seconds of the whole session (None: until quit or Ctrl-C); meshcat: where the scenes are
    drawn, or None."""
    tags = tag_ids(scenario)
    videos = camera_videos(scenario, record_camera)
    recorded = {int(s) for s in recorded_seeds(out, scenario.task, tags, videos)}  # refuses before work
    session = Session(scenario, commander, presses, out, math.inf if duration is None else duration,
                      realtime, meshcat, record_camera=record_camera)
    k = 0
    try:
        while not session.over and session.budget_s > 1e-9:
            seed_k = teleop_seed(seed, k)
            if seed_k not in recorded:
                _run_scene(session, k, seed_k)
                recorded.add(seed_k)
            k += 1
    except KeyboardInterrupt:   # while a scene is built: no episode is open
        say("interrupted")
    held = len(recorded_seeds(out, scenario.task, tags))
    return {"task": scenario.task, "mode": mode, "record": out, "episodes_saved": session.saved,
            "episodes_discarded": session.discarded, "dataset_episodes": held,
            "sim_time_s": round(session.sim_s, 3)}
