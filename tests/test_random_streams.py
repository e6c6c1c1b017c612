"""The named random streams (common/random_streams.py) and what they are for: a
demonstrator whose discrete choices the scene does not predict (docs/evaluation.md
§Multimodal data)."""
from __future__ import annotations

import ast
import pathlib

import numpy as np
import pytest

from apps.bench_demonstrator import bench_demonstrator
from common import random_streams as R

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_a_seed_reproduces_every_stream_and_the_streams_differ():
    firsts = {s: R.generator(7, s).random(4) for s in R.STREAMS}
    for s in R.STREAMS:
        assert np.array_equal(firsts[s], R.generator(7, s).random(4))
    assert len({tuple(v) for v in firsts.values()}) == len(R.STREAMS)
    assert R.integer_seed(7, R.POLICY_SAMPLING) == R.integer_seed(7, R.POLICY_SAMPLING)


def test_the_scene_stream_is_the_seeds_root_so_recorded_scenes_stay_the_same():
    # a seed's scene is what every earlier record of that seed drew: trials pair across studies
    assert np.array_equal(R.generator(11, R.SCENE).random(3), np.random.default_rng(11).random(3))


def test_streams_are_uncorrelated_over_many_seeds():
    seeds = [R.episode_seed(3, e) for e in range(4000)]
    first = {s: np.array([R.generator(x, s).random() for x in seeds]) for s in (R.SCENE, R.DEMONSTRATOR, R.OPERATOR)}
    for a, b in ((R.SCENE, R.DEMONSTRATOR), (R.SCENE, R.OPERATOR), (R.DEMONSTRATOR, R.OPERATOR)):
        assert abs(np.corrcoef(first[a], first[b])[0, 1]) < 0.06   # 4000 draws: SE 0.016


def test_an_unknown_stream_or_episode_source_is_refused():
    with pytest.raises(ValueError, match="random stream 'scenery'"):
        R.generator(1, "scenery")
    with pytest.raises(ValueError, match="episode source"):
        R.episode_seed(1, 0, source="human")


def test_collect_and_teleop_episode_seeds_are_disjoint():
    a = {R.episode_seed(1, e) for e in range(500)}
    b = {R.episode_seed(1, e, source="teleop") for e in range(500)}
    assert not a & b


def test_the_reach_demonstrators_platform_is_independent_of_the_scene():
    """At 400 seeds of `collect --seed 1` (the study's demonstrations). On the code before the
    streams (the demonstrator drew from `default_rng(seed)`, the scene too) this fails:
    right_given_offset_below_0 was 1.0, right_given_offset_above_0 0.0 and
    choice_predictability 1.0 (run with DEMONSTRATOR's spawn key set to None to see it)."""
    f = bench_demonstrator(task="reach", seeds=400)
    assert 0.40 <= f["right_given_offset_below_0"] <= 0.60
    assert 0.40 <= f["right_given_offset_above_0"] <= 0.60
    assert f["choice_predictability"] <= 0.60
    assert 0.25 <= f["agreement_with_offset_rule"] <= 0.75
    assert f["independence_p"] > 0.01


@pytest.mark.parametrize("task", ["tbox", "dishwasher"])
def test_the_push_and_drawer_demonstrators_draws_are_independent_of_the_scene(task):
    """The permutation test of independence over every (draw, scene coordinate) pair; on the
    old code its p was 0.001 and the largest |correlation| 1.0 (the same uniforms)."""
    f = bench_demonstrator(task=task, seeds=400)
    assert f["independence_p"] > 0.01
    assert f["max_abs_correlation"] < 0.25


def test_a_coupled_demonstrator_is_caught(monkeypatch):
    """The measure can fail: with the demonstrator on the scene's stream it reads coupling."""
    monkeypatch.setitem(R._SPAWN_KEY, R.DEMONSTRATOR, None)
    f = bench_demonstrator(task="reach", seeds=200)
    assert f["choice_predictability"] >= 0.95 and f["independence_p"] < 0.01


def _seeded_generator_calls(path: pathlib.Path):
    """(line, argument source) of every np.random.default_rng / SeedSequence call."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                node.func.attr in ("default_rng", "SeedSequence", "RandomState"):
            yield node.lineno, ", ".join(ast.unparse(a) for a in node.args)


def test_systems_diagrams_and_apps_take_randomness_only_through_the_streams():
    """No system, builder or runner makes a generator from a seed of its own: only from a stream
    (the SeedSequence a task hands its demonstrator). The benchmarks' fixed draws are named."""
    allowed = {("apps/bench_demonstrator.py", "0")}   # the permutation test's own shuffles
    bad = []
    for folder in ("systems", "diagrams", "apps"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            for line, args in _seeded_generator_calls(path):
                if args != "stream" and (rel, args) not in allowed:
                    bad.append(f"{rel}:{line}: ({args})")
    assert not bad, "seeded generators outside common/random_streams.py: " + "; ".join(bad)
