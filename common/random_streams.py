"""Independent named random streams of one seed: the one place that turns a seed into
randomness (docs/architecture.md §Random streams).

A trial or an episode has one integer seed, which its record keeps. Every consumer of
randomness takes its own stream of that seed by name, so that no two draws are coupled: the
demonstrator's choice of platform says nothing of where the scene put the platforms.

    scene            the scene's randomised poses and the hands' start offsets
    demonstrator     the scripted demonstrator's plan (platform, speeds, waits, detours)
    operator         the scripted operator of shared autonomy (eval --mode shared)
    disturbance      scripted disturbances of the simulated world
    sensor_noise     noise added to simulated measurements
    policy_sampling  a generative policy's sampling noise

The scene is the seed's root SeedSequence, so that a seed's scene is the one every earlier
record of that seed drew (trials pair across studies); every other stream is a child
spawned from it, `SeedSequence(seed, spawn_key=(k,))`, which NumPy guarantees independent of
the root and of its siblings. The indices k are fixed here and never reused.
"""
from __future__ import annotations

import numpy as np

SCENE = "scene"
DEMONSTRATOR = "demonstrator"
OPERATOR = "operator"
DISTURBANCE = "disturbance"
SENSOR_NOISE = "sensor_noise"
POLICY_SAMPLING = "policy_sampling"

# stream -> spawn key under the seed's root (None: the root itself). Append, never renumber:
# a renumbered stream would silently change every recorded run of it.
_SPAWN_KEY = {SCENE: None, DEMONSTRATOR: 1, OPERATOR: 2, DISTURBANCE: 3, SENSOR_NOISE: 4,
              POLICY_SAMPLING: 5}
STREAMS = tuple(_SPAWN_KEY)

# Seeds of episodes, apart from the streams within one: scripted demonstrations (collect) and
# teleoperated scenes are disjoint so that collect's resume never takes one for the other.
_EPISODE_SOURCES = {"collect": (), "teleop": (1,)}


def seed_sequence(seed: int, stream: str) -> np.random.SeedSequence:
    """The SeedSequence of `stream` for `seed`."""
    if stream not in _SPAWN_KEY:
        raise ValueError(f"random stream {stream!r}: expected one of {', '.join(STREAMS)}")
    key = _SPAWN_KEY[stream]
    seed = int(seed)
    return np.random.SeedSequence(seed) if key is None else np.random.SeedSequence(seed, spawn_key=(key,))


def generator(seed: int, stream: str) -> np.random.Generator:
    """A numpy Generator on `stream` of `seed`."""
    return np.random.Generator(np.random.PCG64(seed_sequence(seed, stream)))


def integer_seed(seed: int, stream: str) -> int:
    """One 32-bit integer of `stream` of `seed`, for a library that seeds from an integer
    (torch's Generator.manual_seed)."""
    return int(seed_sequence(seed, stream).generate_state(1)[0])


def episode_seed(seed: int, episode: int, *, source: str = "collect") -> int:
    """The seed of episode `episode` of a run of `--seed seed` (what the dataset records):
    `source` "collect" (scripted demonstrations) or "teleop" (a person's scenes)."""
    if source not in _EPISODE_SOURCES:
        raise ValueError(f"episode source {source!r}: expected one of {', '.join(_EPISODE_SOURCES)}")
    return int(np.random.SeedSequence([seed, episode, *_EPISODE_SOURCES[source]]).generate_state(1)[0])
