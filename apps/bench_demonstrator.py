"""`run.py bench demonstrator`: how the scripted demonstrator's draws depend on the scene.

It draws N episodes' scenes (diagrams.station.SampleScene) and demonstrator plans
(Task.demonstrator_plan) from the episode seeds that `collect --seed S` would use, without
simulating. Demonstrations are only as multimodal as the demonstrator's choices are
independent of the scene: a choice that the scene predicts is a function of the state, which
a regressor learns as well as a generative policy (docs/evaluation.md §Multimodal data).

Every task: the correlation of every numeric demonstrator draw with every scene
coordinate, and the largest in absolute value, with a permutation test of independence
(the largest |correlation| of N independent draws is not 0: with N = 400 and ~50 pairs its
median is ~0.1); and the task's own figures of its
demonstrator's discrete choices (Task.demonstrator_figures: the reach's platform).
"""
from __future__ import annotations

import numpy as np

from apps.collect import episode_seed
from common import random_streams
from common.errors import UserError
from diagrams.scenario import load_scenario
from diagrams.station import SampleScene
from diagrams.tasks import get_task

MAX_SEEDS = 1_000_000
PERMUTATIONS = 1000  # of the independence test


def _flatten(draws: dict) -> dict:
    """{name: scalar}: arrays become name[i]; tuples of arrays name[j][i]; bools 0/1."""
    flat = {}
    for name, value in draws.items():
        if isinstance(value, tuple):
            flat |= _flatten({f"{name}[{j}]": part for j, part in enumerate(value)})
            continue
        arr = np.ravel(np.asarray(value, float))
        if arr.size == 1:
            flat[name] = float(arr[0])
        else:
            flat |= {f"{name}[{i}]": float(x) for i, x in enumerate(arr)}
    return flat


def draw_table(task: str, seeds: int, seed: int = 1) -> tuple[dict, dict]:
    """({scene coordinate: (N,) array}, {demonstrator draw: (N,) array}) over N episodes."""
    spec = get_task(task)
    spec.require_demonstrator()
    scenario = load_scenario(task=task)
    scene, plan = {}, {}
    for e in range(seeds):
        s = episode_seed(seed, e)
        for name, v in _flatten(SampleScene(scenario, s)).items():
            scene.setdefault(name, []).append(v)
        rng = random_streams.generator(s, random_streams.DEMONSTRATOR)
        for name, v in _flatten(spec.demonstrator_plan(rng)).items():
            plan.setdefault(name, []).append(v)
    as_arrays = lambda d: {k: np.asarray(v) for k, v in d.items()}  # noqa: E731
    return as_arrays(scene), as_arrays(plan)


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    if np.std(a) == 0 or np.std(b) == 0:
        return 0.0   # a constant draw (a coordinate the scenario does not randomise)
    return float(np.corrcoef(a, b)[0, 1])


def _standardised(columns: dict) -> np.ndarray:
    """(N, k) columns at zero mean and unit norm (constant columns stay zero)."""
    m = np.column_stack(list(columns.values())).astype(float)
    m -= m.mean(axis=0)
    norm = np.linalg.norm(m, axis=0)
    return m / np.where(norm > 0, norm, 1.0)


def independence_p(scene: dict, plan: dict, permutations: int = PERMUTATIONS) -> tuple[float, float]:
    """(p, null_median): how often the largest |correlation| of any demonstrator draw with
    any scene coordinate is at least the observed one when the scenes are shuffled across
    the seeds (which makes them independent by construction), and that null's median. A
    coupled demonstrator gives p near 0; an independent one a p spread over (0, 1]."""
    S, D = _standardised(scene), _standardised(plan)
    observed = np.max(np.abs(D.T @ S))
    rng = np.random.default_rng(0)   # the test's own fixed shuffles, not a run's stream
    null = np.array([np.max(np.abs(D.T @ S[rng.permutation(len(S))])) for _ in range(permutations)])
    return float((1 + np.sum(null >= observed - 1e-12)) / (1 + permutations)), float(np.median(null))


def bench_demonstrator(*, task: str, seeds: int, seed: int = 1) -> dict:
    if not 1 <= seeds <= MAX_SEEDS:
        raise UserError(f"--seeds {seeds}: expected an integer in 1..{MAX_SEEDS}")
    scene, plan = draw_table(task, seeds, seed)
    p, null_median = independence_p(scene, plan)
    corr = {d: {s: round(_correlation(plan[d], scene[s]), 4) for s in scene} for d in plan}
    worst = max(((abs(c), d, s) for d, row in corr.items() for s, c in row.items()), default=(0.0, None, None))
    figures = {"task": task, "seeds": seeds, "seed": seed,
               "scene_draws": sorted(scene), "demonstrator_draws": sorted(plan),
               "max_abs_correlation": worst[0], "max_abs_correlation_pair": [worst[1], worst[2]],
               "max_abs_correlation_under_independence_median": round(null_median, 4),
               "independence_p": round(p, 4),
               "correlations": corr}
    spec = get_task(task)
    if spec.demonstrator_figures is not None:
        figures |= spec.demonstrator_figures(scene, plan)
    return figures
