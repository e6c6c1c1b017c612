"""Checkpoint directory: config.json, model.safetensors, train_state.safetensors (no pickle).

  config.json              the RunConfig (plus a 'status' block: epochs done, last loss, …)
  model.safetensors        EMA weights (what inference uses) and the normaliser arrays
                           'normalizer.<name>'
  train_state.safetensors  everything --resume needs: raw and EMA weights, AdamW moments,
                           torch RNG state; epoch, step and numpy RNG state in its metadata

Each file is written to a temporary name and renamed (common.io.write_atomic),
train_state first, so an interrupted save leaves the previous checkpoint usable.

Both weight files carry, in their metadata, the hash of the config's architecture and
sampling fields (RunConfig.config_hash) and those fields themselves: a config.json edited
after training (another method, horizon, stride, fps, …) is refused on load, naming what
differs, instead of running the weights wrongly.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from common.errors import UserError
from common.io import reading, write_atomic
from policies.config import RunConfig
from policies.model import ConditionalUnet1D
from policies.normalizer import Normalizer

CONFIG = "config.json"
MODEL = "model.safetensors"
TRAIN_STATE = "train_state.safetensors"
FORMAT = "talos-multisupport-policy/1"


def _cpu(t: torch.Tensor) -> torch.Tensor:
    return t.detach().to("cpu").contiguous()


def write_safetensors(path: Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str]):
    write_atomic(Path(path), st_save({k: _cpu(v) for k, v in tensors.items()},
                                     metadata={"format": FORMAT, **metadata}))


def read_safetensors(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    path = Path(path)
    with reading(path, "checkpoint file"):
        data = path.read_bytes()
    try:
        tensors = st_load(data)
        header_len = int.from_bytes(data[:8], "little")
        meta = json.loads(data[8:8 + header_len]).get("__metadata__", {}) or {}
    except (SafetensorError, ValueError, AttributeError) as e:  # JSONDecodeError is a ValueError
        raise UserError(f"checkpoint file '{path}' is not a valid safetensors file "
                        f"({' '.join(str(e).split())})") from None
    if meta.get("format") != FORMAT:
        raise UserError(f"checkpoint file '{path}': format {meta.get('format')!r}, expected "
                        f"{FORMAT!r}")
    return tensors, meta


def config_metadata(cfg: RunConfig) -> dict[str, str]:
    """What a weight file records of the config it was trained with."""
    return {"method": cfg.method, "config_hash": cfg.config_hash(),
            "config": json.dumps(cfg.hashed_config(), sort_keys=True)}


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out |= _flat(v, f"{prefix}{k}.")
        else:
            out[f"{prefix}{k}"] = v
    return out


def check_config_matches(cfg: RunConfig, meta: dict[str, str], *, config: Path,
                         weights: Path) -> None:
    """UserError unless `config` is the config the weights in `weights` were trained with."""
    saved = meta.get("config_hash")
    if saved is None or saved == cfg.config_hash():
        return      # (checkpoints written before the hash carry none: nothing to compare)
    try:
        trained = _flat(json.loads(meta.get("config", "")))
    except (ValueError, AttributeError):
        trained = {}
    now = _flat(cfg.hashed_config())
    diffs = [f"{k} {now.get(k)!r}, trained with {trained.get(k)!r}"
             for k in sorted(set(now) | set(trained)) if now.get(k) != trained.get(k)]
    what = "; ".join(diffs[:3]) + ("; …" if len(diffs) > 3 else "") if diffs else \
        f"config hash {cfg.config_hash()[:12]}, the weights' {saved[:12]}"
    raise UserError(f"checkpoint config '{config}' and weights '{weights.name}' do not match "
                    f"({what}): the config was edited after training; restore it or train again")


def save_model(ckpt: Path, ema_model: torch.nn.Module, normalizer: Normalizer, *,
               cfg: RunConfig, epoch: int) -> None:
    tensors = dict(ema_model.state_dict())
    tensors.update({f"normalizer.{k}": torch.from_numpy(v.copy())
                    for k, v in normalizer.to_arrays().items()})
    write_safetensors(Path(ckpt) / MODEL, tensors, {**config_metadata(cfg), "epoch": str(epoch)})


def load_state_dict_checked(model: torch.nn.Module, sd: dict[str, torch.Tensor], source) -> None:
    want = model.state_dict()
    missing = sorted(set(want) - set(sd))
    extra = sorted(set(sd) - set(want))
    bad = [k for k in set(want) & set(sd) if want[k].shape != sd[k].shape]
    if missing or extra or bad:
        raise UserError(f"checkpoint '{source}': weights do not match its config (missing "
                        f"{missing[:3]}, unexpected {extra[:3]}, wrong shape {bad[:3]})")
    for k, v in sd.items():
        if v.is_floating_point() and not torch.isfinite(v).all():
            raise UserError(f"checkpoint '{source}': weight '{k}' holds NaN or inf")
    model.load_state_dict(sd)


def load_model(ckpt: str | Path, *, device: str | torch.device = "cpu"
               ) -> tuple[RunConfig, ConditionalUnet1D, Normalizer]:
    """Config, EMA network (eval mode, on device) and normaliser of a checkpoint."""
    ckpt = Path(ckpt)
    if not ckpt.is_dir():
        raise UserError(f"checkpoint '{ckpt}': no such directory (expected the --out of "
                        "`run.py train`)")
    cfg = RunConfig.load(ckpt / CONFIG)
    tensors, meta = read_safetensors(ckpt / MODEL)
    check_config_matches(cfg, meta, config=ckpt / CONFIG, weights=ckpt / MODEL)
    norm_t = {k[len("normalizer."):]: v.numpy() for k, v in tensors.items()
              if k.startswith("normalizer.")}
    try:
        normalizer = Normalizer.from_arrays(norm_t)
    except KeyError as e:
        raise UserError(f"checkpoint '{ckpt}': normaliser array {e} missing") from None
    if normalizer.state_offset.shape != (cfg.model.state_dim,) or \
            normalizer.action_offset.shape != (cfg.model.action_dim,):
        raise UserError(f"checkpoint '{ckpt}': normaliser sizes do not match the config")
    for k, v in normalizer.to_arrays().items():
        if not np.all(np.isfinite(v)) or (k.endswith("scale") and np.any(v <= 0)):
            raise UserError(f"checkpoint '{ckpt}': normaliser '{k}' is not finite and positive")
    model = ConditionalUnet1D(cfg.model)
    load_state_dict_checked(model, {k: v for k, v in tensors.items()
                                    if not k.startswith("normalizer.")}, ckpt)
    return cfg, model.to(device).eval(), normalizer
