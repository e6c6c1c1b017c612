"""The task registry (diagrams/tasks/) and the diagrams/ import graph."""
import ast
import os
import pathlib

import numpy as np
import pytest

from common.errors import UserError
from diagrams.scenario import scene_models, SCENARIO_DIR, load_scenario
from diagrams.tasks import get_task, task_names

ROOT = pathlib.Path(__file__).resolve().parent.parent


def test_every_task_has_its_scenario_and_its_rules():
    assert set(task_names()) == {"reach", "tbox", "ubox", "dishwasher"}
    for name in task_names():
        task = get_task(name)
        assert task.name == name and os.path.isfile(os.path.join(SCENARIO_DIR, f"{name}.yaml"))
        scenario = load_scenario(task=name)
        assert scenario.task == name
        # every ground-truth frame is a frame of a model the scenario adds
        models = scene_models(scenario)
        assert task.truth_frames and all(f.split("::")[0] in models for f in task.truth_frames.values()), \
            (name, task.truth_frames, models)
        assert task.trial_horizon_s > 0 and (task.policy_of is None or task.policy_of in task_names())
        # a demonstrator's draws can be looked at without simulating (bench demonstrator)
        assert task.demonstrator is None or task.demonstrator_plan is not None


def test_an_unknown_task_names_the_input_and_the_known_ones():
    with pytest.raises(UserError, match=r"'kitchen'.*dishwasher, reach, tbox, ubox"):
        get_task("kitchen")
    with pytest.raises(UserError, match="kitchen"):
        load_scenario(task="kitchen")


def _standing(T):
    state = np.zeros((T, 57))
    state[:, 0] = 1.0      # upright base quaternion
    state[:, 6] = 1.0      # base height
    return state


def test_reach_is_decided_when_the_contact_has_been_held_2_s():
    t = np.arange(0, 5.0, 0.01)
    on = (t >= 2.5).astype(float)[:, None]
    frames = {"timestamp": t, "right_hand.contact_state": on, "robot.state": _standing(len(t))}
    assert get_task("reach").decided(frames)                       # held 2.49 s at t = 4.99
    assert not get_task("reach").decided({k: v[:400] for k, v in frames.items()})  # 1.49 s
    off = dict(frames, **{"right_hand.contact_state": 1.0 - on})
    assert not get_task("reach").decided(off)


def _push_frames(n):
    up = [1.0, 0.0, 0.0, 0.0]
    return {"timestamp": np.arange(n) * 0.01, "robot.state": _standing(n),
            "truth.box.pose": np.tile([0.5, 0.0, 0.75, *up], (n, 1)),
            "truth.left_hand.pose": np.tile([0.4, 0.4, 1.0, *up], (n, 1)),
            "truth.right_hand.pose": np.tile([0.4, -0.4, 1.0, *up], (n, 1))}


def test_push_is_decided_by_a_fall():
    frames = _push_frames(300)
    assert not get_task("tbox").decided(frames)
    frames["robot.state"][200:, 6] = 0.5  # the base dropped 0.5 m
    assert get_task("ubox").decided(frames)


def test_push_is_decided_when_a_hand_touches_the_top_of_the_box():
    frames = _push_frames(300)
    frames["truth.right_hand.pose"][250:, :3] = [0.57, 0.0, 0.85 + 0.05 + 0.005]  # ball 5 mm over the bar
    assert get_task("tbox").decided(frames)
    assert not get_task("tbox").decided({k: v[:250] for k, v in frames.items()})


def test_dishwasher_is_decided_when_both_drawers_are_latched_for_the_dwell():
    def pose(x):
        return np.r_[x, 0.1, 0.5, 1.0, 0, 0, 0]

    def frames(up, low):
        return {"timestamp": np.arange(len(up)) * 1.0,
                "truth.cabinet.pose": np.stack([pose(0.55)] * len(up)),
                "truth.upper_drawer.pose": np.stack([pose(0.55 - u) for u in up]),
                "truth.lower_drawer.pose": np.stack([pose(0.55 - v) for v in low])}

    decided = get_task("dishwasher").decided
    assert decided(frames([0.2, 0.0, 0.0, 0.0], [0.2, 0.003, 0.003, 0.003]))
    assert not decided(frames([0.2, 0.0, 0.0, 0.0], [0.2, 0.2, 0.003, 0.003]))     # latched 1 s only
    assert not decided(frames([0.2, 0.0, 0.0, 0.0], [0.2, 0.01, 0.01, 0.01]))      # 1 cm: not latched
    assert not decided(frames([0.2, 0.0, 0.0, 0.0], [0.2, 0.1, 0.1, 0.1]))


def _import_graph(packages=("diagrams", "apps")):
    modules = {}
    for p in sorted(p for package in packages for p in (ROOT / package).rglob("*.py")):
        parts = p.relative_to(ROOT).with_suffix("").parts
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    graph = {}
    for name, p in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.Import):
                deps |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                deps |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
        graph[name] = {d for d in deps if d in modules and d != name}
    return graph


def test_diagrams_and_apps_modules_import_no_cycle():
    """Every import counts, at the top or inside a function: none may close a cycle."""
    graph, done, path = _import_graph(), set(), []

    def visit(module):
        path.append(module)
        for dep in sorted(graph[module]):
            assert dep not in path, f"import cycle: {' -> '.join(path[path.index(dep):] + [dep])}"
            if dep not in done:
                visit(dep)
        path.pop()
        done.add(module)

    for module in sorted(graph):
        if module not in done:
            visit(module)


def test_the_u_box_carries_the_t_box_tag_so_a_t_box_policy_runs_on_it():
    from diagrams.scenario import load_scenario, tag_ids

    assert tag_ids(load_scenario(task="ubox")) == tag_ids(load_scenario(task="tbox"))
