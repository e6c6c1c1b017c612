"""One configuration per training run, saved as config.json inside the checkpoint.

Defaults follow the paper's Table I and docs/policies.md where they say something, and
Diffusion Policy's low-dimensional U-Net recipe otherwise (AdamW betas/weight decay, EMA
power, cosine schedule with warm-up, squared-cosine noise schedule).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.errors import UserError
from common.io import read_json_object, write_json
from policies import features, methods

CONFIG_SCHEMA = 1
BETA_SCHEDULES = ("squaredcos_cap_v2", "linear")
PREDICTIONS = ("sample", "epsilon")
# What the weights and their sampling depend on: the checkpoint's hash covers these fields
# (`train` is how the weights were made, and --resume may raise its epochs).
HASHED_FIELDS = ("method", "task_name", "tag_ids", "model", "diffusion", "flow", "effectors",
                 "contact_effectors", "fps", "stride", "tau_max")


@dataclass
class ModelConfig:
    """ConditionalUnet1D size. time_embed_dim 88 gives 666,373 parameters for one tag (the
    paper reports 666,029; see policies/model.py for why 88)."""
    state_dim: int = features.state_dim(1)
    action_dim: int = features.ACTION_DIM
    horizon: int = features.HORIZON
    down_dims: tuple[int, ...] = (32, 64, 64)
    kernel_size: int = 5
    n_groups: int = 8
    time_embed_dim: int = 88


# Adam's steps are about lr in size in normalised units of [-1, 1]: above 1 a run can only
# diverge (1e30 was accepted once and diverged after a whole epoch)
MAX_LR = 1.0


@dataclass
class TrainConfig:
    epochs: int = 100             # one epoch = every recorded frame once (paper: 5000)
    batch_size: int = 256
    lr: float = 1e-4              # paper Table I
    weight_decay: float = 1e-6
    betas: tuple[float, float] = (0.95, 0.999)
    warmup_steps: int = 500       # capped at 10 % of all steps for short runs
    ema_power: float = 0.75       # EMA decay 1 − (1 + step)^−power, capped at ema_max_decay
    ema_max_decay: float = 0.9999
    tau_tag_aug_prob: float = 0.5  # chance per sample and tag to replace τ_tag by U[0, 20]
    checkpoint_every_epochs: int = 10
    # also within an epoch, every this many minutes: a run stopped mid-epoch (a session's
    # end) resumes from there instead of running the epoch again (a T-box epoch is ~30 min on CPU)
    checkpoint_every_minutes: float = 10.0
    seed: int = 0

    def validate(self, fail) -> None:
        """fail(message) unless every field is a number in its range."""
        def number(name, lo, hi, *, integer=False, lo_open=False, hi_open=False):
            v = getattr(self, name)
            ok_type = isinstance(v, int) if integer else isinstance(v, (int, float))
            if not ok_type or isinstance(v, bool) or not math.isfinite(v) or \
                    (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi):
                kind = "an integer" if integer else "a number"
                fail(f"train.{name} {v!r}: expected {kind} in {'(' if lo_open else '['}{lo}, "
                     f"{hi}{')' if hi_open else ']'}")

        for name in ("epochs", "batch_size", "checkpoint_every_epochs"):
            number(name, 1, 10**9, integer=True)
        number("warmup_steps", 0, 10**9, integer=True)
        number("seed", 0, 2**32 - 1, integer=True)
        number("lr", 0.0, MAX_LR, lo_open=True)
        number("weight_decay", 0.0, 1.0)
        number("ema_power", 0.0, 10.0, lo_open=True)
        number("ema_max_decay", 0.0, 1.0, hi_open=True)
        number("tau_tag_aug_prob", 0.0, 1.0)
        number("checkpoint_every_minutes", 0.0, 10**6, lo_open=True)
        if not (isinstance(self.betas, (list, tuple)) and len(self.betas) == 2 and all(
                isinstance(b, (int, float)) and not isinstance(b, bool) and 0.0 <= b < 1.0 for b in self.betas)):
            fail(f"train.betas {self.betas!r}: expected two numbers in [0, 1)")


@dataclass
class DiffusionConfig:
    train_steps: int = 100        # DDPM steps (docs/policies.md §Network and methods)
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True      # data are normalised to [-1, 1]
    # network output: "sample" (the clean trajectory, Diffusion Policy's prediction_type
    # "sample") or "epsilon" (the noise, DP's default). "sample" learns the multimodal
    # structure far sooner: on the bimodal test set it keeps both modes after 500 steps
    # where "epsilon" still mixes them within each trajectory after 4000.
    prediction: str = "sample"


@dataclass
class FlowConfig:
    time_scale: float = 100.0     # t ∈ [0, 1] enters the sinusoidal embedding as 100 t, the
                                  # range DDPM's integer steps use, so both get a usable code


@dataclass
class RunConfig:
    method: str
    task_name: str
    tag_ids: list[int]
    model: ModelConfig
    train: TrainConfig = field(default_factory=TrainConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    effectors: list[str] = field(default_factory=lambda: list(features.EFFECTORS))
    contact_effectors: list[str] = field(default_factory=lambda: list(features.CONTACT_EFFECTORS))
    fps: int = features.FPS
    stride: int = features.STRIDE
    tau_max: float = features.TAU_MAX
    dataset: str = ""
    episodes: list[int] | None = None  # the dataset's episodes trained on (None: all of them)
    schema_version: int = CONFIG_SCHEMA

    @property
    def default_sampler(self) -> str:
        return methods.default_sampler(self.method)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def hashed_config(self) -> dict[str, Any]:
        """The architecture and sampling fields, as JSON would give them back."""
        d = self.to_dict()
        return json.loads(json.dumps({k: d[k] for k in HASHED_FIELDS}))

    def config_hash(self) -> str:
        """sha256 of hashed_config(): saved with the weights, compared on load."""
        text = json.dumps(self.hashed_config(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def validate(self, source: str = "config") -> None:
        """UserError naming `source` and the field unless the network can be built from it,
        runs on this code's state and action encodings, and can be sampled."""
        def fail(msg):
            raise UserError(f"{source}: {msg}")

        def positive_int(name, v):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                fail(f"{name} {v!r}: expected an integer ≥ 1")

        if self.method not in methods.METHODS:
            fail(f"method {self.method!r}, expected one of {methods.METHODS}")
        if not isinstance(self.task_name, str) or not self.task_name:
            fail(f"task_name {self.task_name!r}: expected a task name")
        if not isinstance(self.tag_ids, list) or not all(
                isinstance(t, int) and not isinstance(t, bool) for t in self.tag_ids):
            fail(f"tag_ids {self.tag_ids!r}: expected a list of tag ids")
        for name, want in (("effectors", features.EFFECTORS),
                           ("contact_effectors", features.CONTACT_EFFECTORS)):
            if list(getattr(self, name)) != list(want):
                fail(f"{name} {getattr(self, name)}: this code encodes {list(want)}")
        m = self.model
        for name in ("state_dim", "action_dim", "horizon", "kernel_size", "n_groups",
                     "time_embed_dim"):
            positive_int(f"model.{name}", getattr(m, name))
        if not m.down_dims:
            fail("model.down_dims is empty: expected the channels of each level")
        for c in m.down_dims:
            positive_int("model.down_dims entry", c)
        if m.state_dim != features.state_dim(len(self.tag_ids)):
            fail(f"tag_ids {self.tag_ids} give a state of {features.state_dim(len(self.tag_ids))} "
                 f"numbers (20 + 10 × {len(self.tag_ids)} tags), model.state_dim is "
                 f"{m.state_dim}")
        if m.action_dim != features.ACTION_DIM:
            fail(f"model.action_dim {m.action_dim}: the action encoding has {features.ACTION_DIM}")
        if any(c % m.n_groups for c in m.down_dims):
            fail(f"model.n_groups {m.n_groups} does not divide the channels of every level, "
                 f"model.down_dims {list(m.down_dims)} (group norm needs it)")
        levels = 2 ** (len(m.down_dims) - 1)
        if m.horizon % levels:
            fail(f"model.horizon {m.horizon}: the {len(m.down_dims) - 1} down-samplings need a "
                 f"multiple of {levels}")
        if m.kernel_size % 2 == 0:
            fail(f"model.kernel_size {m.kernel_size}: expected an odd size (length-preserving)")
        if m.time_embed_dim % 2 or m.time_embed_dim < 4:
            fail(f"model.time_embed_dim {m.time_embed_dim}: expected an even number ≥ 4")
        positive_int("fps", self.fps)
        positive_int("stride", self.stride)
        positive_int("diffusion.train_steps", self.diffusion.train_steps)
        if self.diffusion.beta_schedule not in BETA_SCHEDULES:
            fail(f"diffusion.beta_schedule {self.diffusion.beta_schedule!r}: expected one of "
                 f"{BETA_SCHEDULES}")
        if self.diffusion.prediction not in PREDICTIONS:
            fail(f"diffusion.prediction {self.diffusion.prediction!r}: expected one of "
                 f"{PREDICTIONS}")
        for name, v in (("tau_max", self.tau_max), ("flow.time_scale", self.flow.time_scale)):
            if not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                fail(f"{name} {v!r}: expected a finite number > 0")
        self.train.validate(fail)

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, source: str = "config") -> "RunConfig":
        try:
            d = dict(d)
            if d.get("schema_version") != CONFIG_SCHEMA:
                raise UserError(f"{source}: schema_version {d.get('schema_version')}, this code "
                                f"reads {CONFIG_SCHEMA}")
            model = ModelConfig(**d.pop("model"))
            model.down_dims = tuple(model.down_dims)
            train = TrainConfig(**d.pop("train"))
            train.betas = tuple(train.betas)
            cfg = cls(model=model, train=train, diffusion=DiffusionConfig(**d.pop("diffusion")),
                      flow=FlowConfig(**d.pop("flow")), **d)
        except (KeyError, TypeError, AttributeError) as e:
            raise UserError(f"{source}: not a policy configuration ({e})") from None
        cfg.validate(source)
        return cfg

    def save(self, path: Path, **extra) -> None:
        """Write as JSON; `extra` (e.g. training status) is stored beside, not read back."""
        write_json(Path(path), {**self.to_dict(), **extra})

    @classmethod
    def load(cls, path: Path) -> "RunConfig":
        path = Path(path)
        d = read_json_object(path, "checkpoint config")
        d.pop("status", None)
        return cls.from_dict(d, source=f"checkpoint config '{path}'")
