"""The task registry: one module per task family in this package declares its tasks.

A task module (reach.py, push.py, dishwasher.py) holds a module-level `TASKS` tuple of
`Task`s; this package finds the modules itself (pkgutil), so adding a task is its scenario
YAML in diagrams/scenarios/, its module here and (with a scripted demonstrator) its LeafSystem
in systems/ — see docs/architecture.md §Adding a task. Modules whose name starts with "_"
are helpers, not tasks.

Everything a Task computes from a run reads the recorded frames only (its module's metrics),
so the same rules score a simulation, a dataset episode or a hardware log.
"""
from __future__ import annotations

import dataclasses as dc
import functools
import importlib
import pkgutil
import typing

import numpy as np

from common import random_streams
from common.errors import UserError

Frames = typing.Mapping[str, typing.Any]   # recorded signal name -> (T, n) array (systems/recorder.py)
# demonstrator(scenario, stream) -> make_source(builder, parts, integrator), the velocity
# source that diagrams/commanders.velocity_commander wires in front of the integrator;
# `stream` is the episode's SeedSequence of the demonstrator (or operator) stream, which each
# make_source turns into a fresh Generator (the same draws however often it is built)
DemonstratorMaker = typing.Callable[[typing.Any, np.random.SeedSequence], typing.Callable]


@dc.dataclass(frozen=True)
class Task:
    """What the diagrams, the runners and the CLI need to know about one task."""

    # The --task name, also the name of its scenario YAML (diagrams/scenarios/<name>.yaml).
    name: str
    # Ground-truth frames to record, name -> scoped plant frame: for metrics, never the policy.
    truth_frames: typing.Mapping[str, str]
    # The figures `run.py sim` reports for one run, from its frames (pure).
    figures: typing.Callable[[Frames], dict]
    # One demonstration's outcome as `run.py collect` logs it, from its frames (pure).
    outcome: typing.Callable[[Frames], dict]
    # Whether the trial's outcome is decided, from the frames recorded so far (pure).
    decided: typing.Callable[[Frames], bool]
    # The scripted demonstrator, or None when the task has none.
    demonstrator: typing.Optional[DemonstratorMaker] = None
    # Dataset-level figures of `run.py collect` from the episodes' outcomes, beyond success_fraction.
    summary: typing.Callable[[typing.Sequence[dict]], dict] = lambda outcomes: {}
    # Simulated seconds after which an evaluation trial ends undecided (the paper's horizons).
    trial_horizon_s: float = 20.0
    # The scripted operator of shared autonomy (`eval --mode shared`), driving the left hand
    # only, made like `demonstrator`; None: the demonstrator stands in (its left hand's plan
    # needs nothing of its right hand's but SEIKO's support state, which the policy sets).
    shared_operator: typing.Optional[DemonstratorMaker] = None
    # One evaluation trial's record from its frames (pure): `figures` plus what the task's
    # plots need (e.g. the T-box's best-distance trace); None: `figures` alone.
    trial_record: typing.Optional[typing.Callable[[Frames], dict]] = None
    # The task's figures of one evaluation from its trial records (common/trials.summarize's
    # `extra`): e.g. the reach's placement error and failure modes.
    trial_summary: typing.Callable[[typing.Sequence[dict]], dict] = lambda records: {}
    # plot(evals, path): the task's figure over evaluations {label: trial records}, or None.
    plot: typing.Optional[typing.Callable[[typing.Mapping[str, list], typing.Any], None]] = None
    # The demonstrator's draws of one episode from a Generator of its stream, as a dict of
    # numbers and arrays (`run.py bench demonstrator`); None: the task has no demonstrator.
    demonstrator_plan: typing.Optional[typing.Callable[[np.random.Generator], dict]] = None
    # The task's figures of its demonstrator's choices against the scene, from
    # ({scene coordinate: (N,)}, {demonstrator draw: (N,)}) over N episodes; None: none.
    demonstrator_figures: typing.Optional[typing.Callable[[dict, dict], dict]] = None
    # The task whose shipped policy (models/policies/<task>_flow) this one runs by default:
    # itself, or e.g. the U-box the T-box's (the paper's out-of-distribution test, §IV-C).
    policy_of: typing.Optional[str] = None

    def record(self, frames: Frames) -> dict:
        """An evaluation trial's figures (common/trials.py stores them)."""
        return (self.trial_record or self.figures)(frames)

    def require_demonstrator(self) -> None:
        """UserError, naming the tasks that have one, when this task has no scripted demonstrator."""
        if self.demonstrator is None:
            names = ", ".join(n for n in task_names() if get_task(n).demonstrator is not None)
            raise UserError(f"--task {self.name}: no scripted demonstrator; the tasks with one "
                            f"are {names}")

    def demonstrator_source(self, scenario, seed: int):
        """The scripted demonstrator as a velocity source maker (diagrams/commanders.py)."""
        self.require_demonstrator()
        return self.demonstrator(scenario, random_streams.seed_sequence(seed, random_streams.DEMONSTRATOR))

    def shared_operator_source(self, scenario, seed: int):
        """The scripted operator of shared autonomy as a velocity source maker."""
        self.require_demonstrator()
        return (self.shared_operator or self.demonstrator)(
            scenario, random_streams.seed_sequence(seed, random_streams.OPERATOR))


@functools.cache
def _registry() -> typing.Dict[str, Task]:
    tasks: typing.Dict[str, Task] = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        for task in getattr(module, "TASKS", ()):
            if task.name in tasks:
                raise RuntimeError(f"task {task.name!r} is declared twice (diagrams/tasks/{info.name}.py)")
            tasks[task.name] = task
    return tasks


def task_names() -> typing.Tuple[str, ...]:
    """Every registered task name, sorted (the order --help and the errors list them in)."""
    return tuple(sorted(_registry()))


def get_task(name: str) -> Task:
    """The task called `name`; UserError naming it and the known names otherwise."""
    task = _registry().get(name)
    if task is None:
        raise UserError(f"unknown task {name!r}: expected one of {', '.join(task_names())}")
    return task
