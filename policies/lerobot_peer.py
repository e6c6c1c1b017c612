"""LeRobot's policies as peers of ours: the policy's view of a dataset for `lerobot-train`,
and a LeRobot `PreTrainedPolicy` behind our policy interface (docs/lerobot.md).

Both need lerobot 0.4.x, which needs torch < 2.11: they run in the venv of docs/lerobot.md,
and import lerobot only when called. Nothing here knows Drake.

**The view.** Our methods learn (state s_k, the next 32 commands at 5 Hz) from every 100 Hz
frame k (policies/features.py). LeRobot's DiffusionPolicy learns (observation, the next
`horizon` dataset frames). So the view is a LeRobot dataset at 5 Hz in which each of our
episodes becomes STRIDE episodes, one per phase (frames o, o + 20, o + 40, …, and the last):
every one of our samples is a sample of the view, and a chunk of 32 view frames spans our
6.4 s.

- `observation.state` (20): the effector commands (position, 6-D rotation) and the contact
  command with τ_eff, as in s_k;
- `observation.environment_state` (10 per tag): the tags' poses and τ_tag, as in s_k
  (LeRobot's diffusion needs an image or an environment state);
- `action` (19): the commands at that frame, absolute: each hand's position and 6-D rotation,
  and the contact command.

Our actions are relative to the state the chunk starts from, which a per-frame LeRobot
action cannot be; `LeRobotPolicy` turns the absolute chunk into our relative trajectory
(`features.relative_actions`), so the stitcher, the hysteresis and the latency downstream
are those of our methods.
"""
from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common.errors import UserError, optional_import
from common.io import read_json_object, write_json
from policies import features

PREFIX = "lerobot:"  # `--policy lerobot:<dir>`
STATE_KEY, ENV_KEY, ACTION_KEY = "observation.state", "observation.environment_state", "action"
ROBOT_DIM = features.STATE_BASE_DIM                    # 20: effectors, contact, τ_eff
ACTION_ABS_DIM = features.EFFECTOR_STATE_DIM * len(features.EFFECTORS) + len(features.CONTACT_EFFECTORS)


def require_lerobot(what: str):
    """The lerobot package, or a UserError saying how to get it."""
    return optional_import("lerobot", f"{what} needs lerobot 0.4.x, which is not installed in this "
                                      "Python; docs/lerobot.md sets up its venv (lerobot needs torch < 2.11)")


def is_lerobot_policy(spec: str) -> bool:
    return str(spec).startswith(PREFIX)


def view_features(tag_ids: Sequence[int]) -> dict:
    """The view's features in LeRobot's `features` form."""
    names = features.state_names(tag_ids)
    action = names[:ACTION_ABS_DIM]   # the effector poses and the contact command of s_k
    return {STATE_KEY: {"dtype": "float32", "shape": (ROBOT_DIM,), "names": names[:ROBOT_DIM]},
            ENV_KEY: {"dtype": "float32", "shape": (len(names) - ROBOT_DIM,), "names": names[ROBOT_DIM:]},
            ACTION_KEY: {"dtype": "float32", "shape": (ACTION_ABS_DIM,), "names": action}}


def view_frames(episode: dict, tag_ids: Sequence[int], phase: int, stride: int = features.STRIDE) -> list[dict]:
    """The view's frames of one of our episodes at one phase: frames phase, phase + stride, …,
    and the episode's last frame, so that LeRobot's padding past the end repeats the frame
    ours repeats (features.chunk_indices)."""
    s = features.encode_state(episode, tag_ids=tag_ids)
    idx = list(range(phase, len(s), stride))
    if idx and idx[-1] != len(s) - 1:
        idx.append(len(s) - 1)
    s = s[idx].astype(np.float32)
    return [{STATE_KEY: row[:ROBOT_DIM], ENV_KEY: row[ROBOT_DIM:], ACTION_KEY: row[:ACTION_ABS_DIM].copy()}
            for row in s]


def write_view(dataset: str | os.PathLike, out: str | os.PathLike, *, stride: int = features.STRIDE) -> dict:
    """Writes the view of `dataset` to `out` with LeRobot's own writer; returns its figures."""
    require_lerobot("the LeRobot view of a dataset")
    import sys

    from datasets.utils.logging import disable_progress_bar
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    from policies.dataset.reader import DatasetReader

    disable_progress_bar()   # one bar of ours (on a terminal), not one per saved episode

    src = DatasetReader(dataset)
    if src.fps % stride:
        raise UserError(f"dataset '{dataset}' at {src.fps} Hz: not a multiple of the stride {stride}")
    out = Path(out)
    if out.exists():
        raise UserError(f"--out {out}: already exists (the view is written whole, into a new directory)")
    view = LeRobotDataset.create(repo_id=f"talos/{src.task_name}_policy_view", fps=src.fps // stride,
                                 features=view_features(src.tag_ids), robot_type="talos", root=out,
                                 use_videos=False)
    columns = [c for c in src.features if c.split(".")[0] in
               {*features.EFFECTORS, *(f"tag_{t}" for t in src.tag_ids)}]
    frames = 0
    for i in tqdm(range(src.num_episodes), desc="lerobot-view", unit="episode", disable=not sys.stderr.isatty()):
        episode = src.episode(i, columns=columns)
        for phase in range(stride):
            rows = view_frames(episode, src.tag_ids, phase, stride)
            for row in rows:
                view.add_frame(row | {"task": src.task_name})
            view.save_episode()
            frames += len(rows)
    view.finalize()
    stats_path = out / "meta" / "stats.json"
    write_json(stats_path, widened_stats(read_json_object(stats_path, "the view's stats"), len(src.tag_ids)))
    return {"episodes": src.num_episodes * stride, "frames": frames, "fps": src.fps // stride}


def widened_stats(stats: dict, n_tags: int) -> dict:
    """The view's stats with each state and action number's min and max set to the range our
    normaliser uses (policies/normalizer.state_ranges): the known ranges of rotations, contact
    and τ, positions at least 10 cm wide. LeRobot's min–max divides by max − min: a number
    that never moves in the demonstrations (reach's left hand, both hands' orientation) would
    otherwise turn a float's rounding in the loop into inputs of ±7, far outside the −1 it
    trained on (results/reach_lerobot/REPORT.md)."""
    from policies.normalizer import state_ranges

    env = stats.get(ENV_KEY)
    lo = np.r_[stats[STATE_KEY]["min"], env["min"] if env else []]
    hi = np.r_[stats[STATE_KEY]["max"], env["max"] if env else []]
    lo, hi = state_ranges(lo, hi, n_tags)
    out = {k: dict(v) for k, v in stats.items()}
    for key, part in ((STATE_KEY, slice(0, ROBOT_DIM)), (ENV_KEY, slice(ROBOT_DIM, None)),
                      (ACTION_KEY, slice(0, ACTION_ABS_DIM))):
        if key in out:
            out[key]["min"], out[key]["max"] = lo[part].tolist(), hi[part].tolist()
    return out


class LeRobotPolicy:
    """A LeRobot PreTrainedPolicy trained on the view, behind our Policy's interface
    (policies/inference.Policy: predict, check_compatible, reseed, sampler)."""

    method = "lerobot"

    def __init__(self, path: str | os.PathLike, *, device: str = "cpu", seed: int | None = None,
                 threads: int | None = 1):
        require_lerobot(f"--policy {PREFIX}{path}")
        import torch
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        path = Path(path)
        if not (path / "config.json").is_file():
            raise UserError(f"--policy {PREFIX}{path}: no config.json (expected a LeRobot "
                            "pretrained_model directory, as lerobot-train writes)")
        if threads is not None:
            torch.set_num_threads(int(threads))
        cfg = PreTrainedConfig.from_pretrained(path)
        self._policy = get_policy_class(cfg.type).from_pretrained(path).to(device).eval()
        self._pre, self._post = make_pre_post_processors(self._policy.config, pretrained_path=str(path))
        feats = self._policy.config.input_features
        if STATE_KEY not in feats or feats[STATE_KEY].shape != (ROBOT_DIM,):
            raise UserError(f"--policy {PREFIX}{path}: its {STATE_KEY} is not the view's "
                            f"({ROBOT_DIM} numbers; docs/lerobot.md)")
        env = feats.get(ENV_KEY)
        self._n_tags = 0 if env is None else env.shape[0] // features.TAG_STATE_DIM
        self.horizon = int(getattr(self._policy.config, "horizon", 0) or self._policy.config.chunk_size)
        self._torch, self._device = torch, device
        self.generator = torch.Generator(device=device)
        self.reseed(seed)
        self.sampler, self.latency_sampler = _samplers(self._policy.config)

    def reseed(self, seed: int | None) -> None:
        """The diffusion's initial noise from `seed` (None: a random one), as our Policy does."""
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(int(seed))

    def check_compatible(self, tag_ids: Sequence[int], **_) -> None:
        if len(tag_ids) != self._n_tags:
            raise UserError(f"LeRobot policy trained with {self._n_tags} tag(s), the scenario has "
                            f"{len(tag_ids)} {list(tag_ids)}")

    def predict(self, state: np.ndarray) -> np.ndarray:
        """(state_dim,) encoded state → (horizon, 13) relative trajectory, as Policy.predict."""
        torch = self._torch
        s = np.asarray(state, np.float64)
        if not np.all(np.isfinite(s)):
            raise UserError("state holds NaN or inf: refusing to predict")
        obs = {STATE_KEY: torch.from_numpy(s[:ROBOT_DIM].astype(np.float32))[None],
               ENV_KEY: torch.from_numpy(s[ROBOT_DIM:].astype(np.float32))[None]}
        batch = self._pre(obs)
        kwargs = {}
        if hasattr(self._policy, "diffusion"):  # the chunk's initial noise from our generator
            cfg = self._policy.config
            kwargs["noise"] = torch.randn((1, cfg.horizon, cfg.action_feature.shape[0]),
                                          generator=self.generator, device=self._device)
        self._policy.reset()
        # the scheduler's per-step noise comes from torch's global generator: seeded from ours
        # inside a fork, so a trial's seed fixes it and nothing else's randomness moves
        seed = int(torch.randint(0, 2**62, (1,), generator=self.generator))
        with torch.random.fork_rng(devices=[]), torch.inference_mode():
            torch.manual_seed(seed)
            steps = [self._post(self._policy.select_action(dict(batch), **kwargs)) for _ in range(self._chunk_len())]
        absolute = torch.cat([a.reshape(1, -1) for a in steps]).cpu().numpy().astype(np.float64)
        return relative_chunk(absolute, s)

    def _chunk_len(self) -> int:
        return int(getattr(self._policy.config, "n_action_steps", self.horizon))


def _samplers(cfg) -> tuple[str, str]:
    """The policy's label in the records (e.g. lerobot-diffusion:100) and the sampler of ours
    whose paper inference time delays its trajectories (the diffusion's scheduler and step
    count; a one-pass policy such as ACT as the supervised regressor)."""
    if cfg.type == "diffusion":
        steps = cfg.num_inference_steps or cfg.num_train_timesteps
        return f"lerobot-diffusion:{steps}", f"{cfg.noise_scheduler_type.lower()}:{steps}"
    return f"lerobot-{cfg.type}", "supervised"


def relative_chunk(absolute: np.ndarray, state: np.ndarray) -> np.ndarray:
    """(H, 19) absolute commands (positions, 6-D rotations, contact) → our (H, 13) relative
    trajectory from the state's current commands (policies/features.relative_actions)."""
    a = np.asarray(absolute, np.float64)
    if a.ndim != 2 or a.shape[1] != ACTION_ABS_DIM:
        raise UserError(f"LeRobot action chunk of shape {a.shape}: expected (horizon, {ACTION_ABS_DIM})")
    E, d = len(features.EFFECTORS), features.EFFECTOR_STATE_DIM
    cur = np.asarray(state, np.float64)[:E * d].reshape(E, d)
    fut = a[:, :E * d].reshape(len(a), E, d)
    return features.relative_actions(cur[:, :3], features.matrix_from_rot6d(cur[:, 3:]),
                                     fut[..., :3], features.matrix_from_rot6d(fut[..., 3:]),
                                     a[:, E * d:])
