"""A task's closed loop as a Gymnasium environment.

The loop is the one every mode runs (diagrams/loop_builder.build_loop): the hydroelastic
plant, the rendered head camera and its tag detection, SEIKO's QP. Its commander holds the
effector commands that `step` sets (diagrams/commanders.pose_commander), so an agent acts
through the same interface as the policy runner:

- action (15): the left hand's and the right hand's pose commands in the world (x, y, z,
  qw, qx, qy, qz each; quaternions are normalised) and the right hand's contact request
  (≥ 0.5: make the support), the layout of a dataset's `action` (docs/policies.md);
- observation: {"state": the policy's state vector (policies.features.encode_state: effector
  command poses, contact state and τ, each tag's pose and τ)} and, with `image=True`,
  {"pixels": the head camera's colour image (480×640×3)};
- one step is `control_period` simulated seconds (default 0.1 s, 10 Hz);
- `reset(seed=S)` draws the scene as trial S does (common/random_streams.py): the same seed
  gives the same first observation;
- terminated: the task's trial-end rule (Task.decided); truncated: the task's horizon
  (Task.trial_horizon_s) or `max_episode_seconds`;
- reward: 1 on the step the trial ends in success, else 0 (the tasks' outcomes are binary);
- info: "sim_time_s", and at the episode's end the task's trial figures (Task.record, e.g.
  the reach's placement error) with "success".
"""
from __future__ import annotations

import typing

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from diagrams.scenario import load_scenario, tag_ids as scenario_tag_ids
from diagrams.tasks import get_task
from policies import features

ENV_IDS = {"TalosReach-v0": "reach", "TalosTBox-v0": "tbox", "TalosUBox-v0": "ubox",
           "TalosDishwasher-v0": "dishwasher"}
ACTION_DIM = 15
IMAGE_SHAPE = (480, 640, 3)


class TalosEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, task: str = "reach", *, control_period: float = 0.1, image: bool = False,
                 max_episode_seconds: float | None = None, render_mode: str | None = None):
        self.spec_task = get_task(task)
        self.scenario = load_scenario(task=task)
        self.tags = scenario_tag_ids(self.scenario)
        if not control_period > 0:
            raise ValueError(f"control_period {control_period}: expected seconds > 0")
        self.control_period = float(control_period)
        self.horizon = min(self.spec_task.trial_horizon_s, max_episode_seconds or np.inf)
        self.image, self.render_mode = image, render_mode
        n = features.state_dim(len(self.tags))
        # poses in m within a few metres, rotations as 6D unit vectors, τ (contact and tags,
        # an unseen tag's at its clamp) in [0, TAU_MAX]
        hi = max(10.0, float(features.TAU_MAX))
        obs = {"state": spaces.Box(-hi, hi, (n,), np.float32)}
        if image:
            obs["pixels"] = spaces.Box(0, 255, IMAGE_SHAPE, np.uint8)
        self.observation_space = spaces.Dict(obs)
        lo = np.r_[[-2.0] * 3, [-1.0] * 4, [-2.0] * 3, [-1.0] * 4, 0.0].astype(np.float32)
        hi = np.r_[[2.0] * 3, [1.0] * 4, [2.0] * 3, [1.0] * 4, 1.0].astype(np.float32)
        self.action_space = spaces.Box(lo, hi, dtype=np.float32)
        self._loop = self._sim = None

    # -- the loop -------------------------------------------------------------------------
    def _build(self, seed: int) -> None:
        from pydrake.systems.analysis import Simulator

        from diagrams.commanders import pose_commander
        from diagrams.loop_builder import build_loop
        from apps.simulator_tools import release_diagram

        if self._loop is not None:
            release_diagram(self._loop.diagram)
        self.scenario.random_seed = seed
        self.scenario.simulation_duration = self.horizon
        self._loop = build_loop(self.scenario, seed=seed, add_commander=pose_commander())
        self._sim = Simulator(self._loop.diagram)
        self._sim.Initialize()
        self._source = self._loop.commands.systems["source"]

    def _root(self):
        return self._sim.get_mutable_context()

    def _frames(self) -> dict:
        return self._loop.recorder.frames(self._root())

    def _observation(self, frames) -> dict:
        cols = [features.pose_column(e) for e in features.EFFECTORS]
        cols += [c for e in features.CONTACT_EFFECTORS for c in (features.contact_column(e), features.tau_column(e))]
        cols += [c for t in self.tags for c in (features.tag_pose_column(t), features.tag_tau_column(t))]
        last = {c: np.ravel(frames[c][-1]) if np.size(frames[c][-1]) > 1 else float(np.ravel(frames[c][-1])[0])
                for c in cols}
        obs = {"state": features.encode_state(last, tag_ids=self.tags).astype(np.float32)}
        if self.image:
            obs["pixels"] = self.render()
        return obs

    # -- the Gymnasium API ----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**31))
        self._seed = int(seed)
        self._build(self._seed)
        self._sim.AdvanceTo(self.control_period)   # the recorder's first samples
        return self._observation(self._frames()), {"sim_time_s": self.control_period, "seed": self._seed}

    def step(self, action):
        a = np.asarray(action, float).reshape(ACTION_DIM)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action holds NaN or inf: {a}")
        ctx = self._source.GetMyContextFromRoot(self._root())
        for k, hand in enumerate(features.EFFECTORS):
            pose = a[7 * k:7 * k + 7].copy()
            norm = np.linalg.norm(pose[3:])
            pose[3:] = pose[3:] / norm if norm > 1e-9 else [1.0, 0.0, 0.0, 0.0]
            self._source.set_pose(ctx, hand, pose)
        self._source.set_contact(ctx, "right_hand", float(a[14] >= 0.5))
        t = min(self.horizon, self._root().get_time() + self.control_period)
        self._sim.AdvanceTo(t)
        frames = self._frames()
        terminated = bool(self.spec_task.decided(frames))
        truncated = not terminated and t >= self.horizon - 1e-9
        info: dict[str, typing.Any] = {"sim_time_s": round(t, 3)}
        reward = 0.0
        if terminated or truncated:
            info |= self.spec_task.record(frames)
            reward = float(bool(info.get("success")))
        return self._observation(frames), reward, terminated, truncated, info

    def render(self):
        station = self._loop.parts.station
        port = station.GetOutputPort("head_camera.rgb_image")
        image = port.Eval(station.GetMyContextFromRoot(self._root())).data
        return np.ascontiguousarray(image[:, :, :3])

    def close(self):
        if self._loop is not None:
            from apps.simulator_tools import release_diagram

            release_diagram(self._loop.diagram)
            self._loop = self._sim = None

    def start_action(self) -> np.ndarray:
        """The action that holds every command where it is now, contact as it is."""
        ctx = self._source.GetMyContextFromRoot(self._root())
        poses = [self._source.pose(ctx, h) for h in features.EFFECTORS]
        return np.r_[poses[0], poses[1], 0.0].astype(np.float32)


def register() -> None:
    """Registers the four environments with Gymnasium (idempotent)."""
    for env_id, task in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="envs.talos:TalosEnv", kwargs={"task": task})
