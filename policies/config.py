"""One configuration per training run, saved as config.json inside the checkpoint.

Defaults follow the paper's Table I and DESIGN §7 where they say something, and Diffusion
Policy's low-dimensional U-Net recipe otherwise (AdamW betas/weight decay, EMA power, cosine
schedule with warm-up, squared-cosine noise schedule).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.errors import UserError
from policies import features as F

CONFIG_SCHEMA = 1
METHODS = ("flow", "ddpm", "supervised")
DEFAULT_SAMPLER = {"flow": "flow:20", "ddpm": "ddpm:100", "supervised": "supervised"}


@dataclass
class ModelConfig:
    """ConditionalUnet1D size. time_embed_dim 88 gives 666,373 parameters for one tag (the
    paper reports 666,029; see policies/model.py for why 88)."""
    state_dim: int = F.state_dim(1)
    action_dim: int = F.ACTION_DIM
    horizon: int = F.HORIZON
    down_dims: tuple[int, ...] = (32, 64, 64)
    kernel_size: int = 5
    n_groups: int = 8
    time_embed_dim: int = 88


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
    seed: int = 0


@dataclass
class DiffusionConfig:
    train_steps: int = 100        # DDPM steps (DESIGN §7)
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
    effectors: list[str] = field(default_factory=lambda: list(F.EFFECTORS))
    contact_effectors: list[str] = field(default_factory=lambda: list(F.CONTACT_EFFECTORS))
    fps: int = F.FPS
    stride: int = F.STRIDE
    tau_max: float = F.TAU_MAX
    dataset: str = ""
    schema_version: int = CONFIG_SCHEMA

    @property
    def default_sampler(self) -> str:
        return DEFAULT_SAMPLER[self.method]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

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
        except (KeyError, TypeError) as e:
            raise UserError(f"{source}: not a policy configuration ({e})") from None
        if cfg.method not in METHODS:
            raise UserError(f"{source}: method {cfg.method!r}, expected one of {METHODS}")
        return cfg

    def save(self, path: Path, **extra) -> None:
        """Write as JSON; `extra` (e.g. training status) is stored beside, not read back."""
        from policies.lerobot_dataset import _write_json

        _write_json(Path(path), {**self.to_dict(), **extra})

    @classmethod
    def load(cls, path: Path) -> "RunConfig":
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise UserError(f"checkpoint config '{path}' not found") from None
        except json.JSONDecodeError as e:
            raise UserError(f"checkpoint config '{path}': invalid JSON ({e})") from None
        d.pop("status", None)
        return cls.from_dict(d, source=str(path))
