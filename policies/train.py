"""Training workspace: `python run.py train --dataset DIR --method flow|ddpm|supervised --out CKPT`.

AdamW (lr 1e-4, paper Table I), cosine learning-rate schedule after a linear warm-up, EMA
of the weights (the EMA network is what gets saved for inference), τ_tag randomisation,
checkpoints every `checkpoint_every_epochs` and at the end (also on Ctrl-C), and --resume,
which continues bit-for-bit where the last checkpoint stopped (same data order, noise and
optimizer state). An epoch is one pass over every recorded frame.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
import os
import sys
import time

from collections.abc import Mapping, Sequence
from pathlib import Path

# OpenMP threads that spin while waiting make CPU training 10-30x slower as soon as anything
# else runs on the cores (measured on the 2-core machine: 0.3 s → 10 s per step). Passive
# waiting costs little when the cores are free. Only effective before torch is first imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm

from common.errors import UserError
from common.io import check_output_dir, read_json_object, refuse_foreign_output, sole_writer
from policies import checkpoint as ck
from policies import features
from policies.config import DiffusionConfig, ModelConfig, RunConfig, TrainConfig
from policies.data import TrainingSet, check_episodes
from policies.device import torch_device
from policies.dataset import DatasetReader
from policies.methods import METHODS, make_method
from policies.model import ConditionalUnet1D, count_parameters
from policies.normalizer import Normalizer


class EMA:
    """Exponential moving average of the weights, decay 1 − (1 + k)^−power after k updates
    (Diffusion Policy's warm-up: early weights are forgotten fast), capped at max_decay."""

    def __init__(self, model: torch.nn.Module, *, power: float, max_decay: float):
        self.model = ConditionalUnet1D(model.cfg).to(next(model.parameters()).device)
        self.model.load_state_dict(model.state_dict())
        self.model.requires_grad_(False)
        self.power, self.max_decay, self.updates = power, max_decay, 0

    def decay(self) -> float:
        if self.updates == 0:
            return 0.0
        return min(self.max_decay, max(0.0, 1.0 - (1.0 + self.updates) ** -self.power))

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        d = self.decay()
        # ema ← d·ema + (1 − d)·p, as one lerp over all parameters (0.8 → 0.15 ms on CPU)
        torch._foreach_lerp_(list(self.model.parameters()), [p.detach() for p in model.parameters()], 1.0 - d)
        self.updates += 1


def lr_factor(step: int, *, warmup: int, total: int) -> float:
    """Linear warm-up to 1, then cosine decay to 0 at `total` steps."""
    if step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


@dataclass
class _EpochPart:
    """How far into an epoch a mid-epoch checkpoint is: its batch order, the batches done
    and their summed loss (train_state keeps them; the rng state saved is the current one)."""

    perm: np.ndarray
    batches: int
    loss_sum: float


def _save(out: Path, cfg: RunConfig, model, ema: EMA, opt, normalizer, *, epoch: int,
          step: int, rng: np.random.Generator, tgen: torch.Generator, status: dict,
          part: _EpochPart | None = None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    tensors.update({f"ema.{k}": v for k, v in ema.model.state_dict().items()})
    osd = opt.state_dict()
    for pid, st in osd["state"].items():
        for name, v in st.items():
            tensors[f"optim.{pid}.{name}"] = v if torch.is_tensor(v) else torch.tensor(v)
    tensors["rng.torch"] = tgen.get_state()
    meta = {"epoch": str(epoch), "step": str(step), "ema_updates": str(ema.updates),
            "numpy_rng": json.dumps(rng.bit_generator.state),
            "optim_param_groups": json.dumps(osd["param_groups"]), **ck.config_metadata(cfg)}
    if part is not None:
        tensors["epoch.perm"] = torch.from_numpy(np.ascontiguousarray(part.perm, dtype=np.int64))
        meta |= {"batches_into_epoch": str(part.batches), "epoch_loss_sum": repr(part.loss_sum)}
    # resume state first, inference weights second, config last: each rename is atomic and a
    # crash in between leaves files that are each consistent on their own
    ck.write_safetensors(out / ck.TRAIN_STATE, tensors, meta)
    ck.save_model(out, ema.model, normalizer, cfg=cfg, epoch=epoch)
    cfg.save(out / ck.CONFIG, status=status)


def _load_train_state(out: Path, cfg: RunConfig, model, ema: EMA, opt, tgen: torch.Generator):
    tensors, meta = ck.read_safetensors(out / ck.TRAIN_STATE)
    ck.check_config_matches(cfg, meta, config=out / ck.CONFIG, weights=out / ck.TRAIN_STATE)
    ck.load_state_dict_checked(model, {k[6:]: v for k, v in tensors.items()
                                       if k.startswith("model.")}, out)
    ck.load_state_dict_checked(ema.model, {k[4:]: v for k, v in tensors.items()
                                           if k.startswith("ema.")}, out)
    ema.updates = int(meta["ema_updates"])
    state: dict[int, dict] = {}
    for k, v in tensors.items():
        if k.startswith("optim."):
            _, pid, name = k.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": json.loads(meta["optim_param_groups"])})
    tgen.set_state(tensors["rng.torch"])
    rng = np.random.default_rng()
    rng.bit_generator.state = json.loads(meta["numpy_rng"])
    part = None
    if "batches_into_epoch" in meta:
        part = _EpochPart(tensors["epoch.perm"].numpy(), int(meta["batches_into_epoch"]),
                          float(meta["epoch_loss_sum"]))
    return int(meta["epoch"]), int(meta["step"]), rng, part


def _new_config(ds: DatasetReader, method: str, *, epochs, batch_size, seed, model_config,
                train_config, diffusion_config, dataset) -> RunConfig:
    try:
        mcfg = ModelConfig(**{"state_dim": features.state_dim(len(ds.tag_ids)),
                              **(model_config or {})})
        mcfg.down_dims = tuple(mcfg.down_dims)
        tcfg = TrainConfig(**(train_config or {}))
        dcfg = DiffusionConfig(**(diffusion_config or {}))
    except TypeError as e:
        raise UserError(f"training configuration: {e}") from None
    if mcfg.state_dim != features.state_dim(len(ds.tag_ids)):
        raise UserError(f"model state_dim {mcfg.state_dim}: the dataset's {len(ds.tag_ids)} "
                        f"tag(s) give {features.state_dim(len(ds.tag_ids))}")
    if epochs is not None:
        tcfg.epochs = epochs
    if batch_size is not None:
        tcfg.batch_size = batch_size
    tcfg.seed = seed
    cfg = RunConfig(method=method, task_name=ds.task_name, tag_ids=ds.tag_ids, model=mcfg,
                    train=tcfg, diffusion=dcfg, dataset=_dataset_label(dataset))
    cfg.validate("training configuration")
    return cfg


def _dataset_label(dataset: str) -> str:
    """How config.json names its data: relative to the working directory when inside it,
    else the directory's name — never a machine's absolute path, since checkpoints are
    shipped (the dataset's own metadata identifies it)."""
    path = Path(dataset).resolve()
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return path.name


def train(dataset: str, method: str, out: str, epochs: int | None = None, device: str = "cpu",
          resume: bool = False, seed: int = 0, batch_size: int | None = None, *,
          model_config: Mapping | None = None, train_config: Mapping | None = None,
          diffusion_config: Mapping | None = None, stop_after_epochs: int | None = None,
          stop_after_steps: int | None = None, progress: bool = True,
          episodes: list[int] | None = None, threads: int | None = 1,
          progress_position: int | None = None, tasks: Sequence[str] | None = None) -> dict:
    """Train (or resume) a policy; returns the run's figures.

    model_config / train_config / diffusion_config override ModelConfig / TrainConfig /
    DiffusionConfig fields of a new run (e.g. a small network for tests). stop_after_epochs ends this call after that many epochs
    with a checkpoint, to continue later with resume=True; stop_after_steps after that many
    steps of this call, mid-epoch if so (as a session's end would, after a mid-epoch save). `episodes` selects the dataset's
    episodes to train on (None: all); a resumed run keeps its own selection. `threads`: torch's
    CPU threads (process-wide; None leaves torch's setting); `progress_position`: the line of
    this run's progress bar when several train side by side. `tasks`: the task names a
    dataset may hold (the caller's registry; None: not checked).
    """
    _check_arguments(method, epochs=epochs, batch_size=batch_size, stop_after_epochs=stop_after_epochs,
                     stop_after_steps=stop_after_steps, threads=threads)
    dev = torch_device(device, "--device")
    if dev.type == "cpu" and threads is not None:
        # One thread by default: on the 2-core machine a step at batch 64 takes about twice as
        # long with two threads as with one, and two runs side by side then use both cores
        # (docs/performance.md §Training).
        torch.set_num_threads(int(threads))
    out = Path(out)
    check_output_dir(out, "--out")      # before the training run, not after it
    refuse_foreign_output(out, "--out", kind="checkpoint")
    ds = _checked_dataset(dataset, tasks)
    if resume:
        cfg = _resumed_config(out, ds, dataset, method, epochs=epochs, batch_size=batch_size, episodes=episodes)
    else:
        # a train state without config.json is a first save cut short (a full disk): no
        # checkpoint, so a new run writes over it
        if (out / ck.CONFIG).exists():
            raise UserError(f"--out '{out}' already holds a checkpoint: pass --resume to "
                            "continue it, or choose another directory")
        cfg = _new_config(ds, method, epochs=epochs, batch_size=batch_size, seed=seed,
                          model_config=model_config, train_config=train_config,
                          diffusion_config=diffusion_config, dataset=dataset)
        cfg.episodes = None if episodes is None else check_episodes(ds, list(episodes))
    with sole_writer(out, "--out"):
        return _train_run(cfg, ds, out, dev, method, resume=resume, stop_after_epochs=stop_after_epochs,
                          stop_after_steps=stop_after_steps, progress=progress, position=progress_position)


def _train_run(cfg: RunConfig, ds: DatasetReader, out: Path, dev, method: str, *, resume: bool,
               stop_after_epochs, stop_after_steps, progress: bool, position) -> dict:
    run = _Run.start(cfg, ds, out, dev, resume=resume)
    last_epoch = cfg.train.epochs if stop_after_epochs is None else min(cfg.train.epochs,
                                                                        run.epoch + stop_after_epochs)
    if run.epoch >= last_epoch:             # resumed a run that is already complete
        old = read_json_object(out / ck.CONFIG, "checkpoint config").get("status", {})
        return run.figures(method, final_loss=old.get("last_epoch_loss"), seconds=0.0)
    t0 = time.perf_counter()
    epoch_loss = run.epochs(last_epoch, stop_after_steps=stop_after_steps, progress=progress,
                            position=position, desc=f"train {method}")
    return run.figures(method, final_loss=epoch_loss, seconds=round(time.perf_counter() - t0, 2))


def _check_arguments(method: str, **counts) -> None:
    if method not in METHODS:
        raise UserError(f"--method {method!r}: expected one of {', '.join(METHODS)}")
    names = {"epochs": "--epochs", "batch_size": "--batch-size", "threads": "--threads"}
    for name, v in counts.items():
        if v is not None and v < 1:
            raise UserError(f"{names.get(name, name)} {v}: expected a positive integer")


def _checked_dataset(dataset: str, tasks) -> DatasetReader:
    ds = DatasetReader(dataset)
    if tasks is not None and ds.task_name not in tasks:
        raise UserError(f"dataset '{dataset}': task_name {ds.task_name!r} is not a task: expected "
                        f"one of {', '.join(tasks)}")
    ds.verify()
    return ds


def _resumed_config(out: Path, ds: DatasetReader, dataset: str, method: str, *, epochs, batch_size,
                    episodes) -> RunConfig:
    """The checkpoint's configuration, checked against what this call asks for."""
    if not (out / ck.TRAIN_STATE).is_file():
        raise UserError(f"--resume: '{out}' holds no {ck.TRAIN_STATE} to continue from")
    if not (out / ck.CONFIG).is_file():
        raise UserError(f"--resume: '{out}' holds a {ck.TRAIN_STATE} without {ck.CONFIG} (its "
                        "first save was cut short): train again without --resume")
    cfg = RunConfig.load(out / ck.CONFIG)
    if cfg.method != method:
        raise UserError(f"--resume: '{out}' was trained with --method {cfg.method}, not {method}")
    if cfg.tag_ids != ds.tag_ids or cfg.task_name != ds.task_name:
        raise UserError(f"--resume: '{out}' was trained on task {cfg.task_name!r} with "
                        f"tags {cfg.tag_ids}; dataset '{dataset}' has {ds.task_name!r} "
                        f"with tags {ds.tag_ids}")
    if batch_size is not None and batch_size != cfg.train.batch_size:
        raise UserError(f"--batch-size {batch_size}: resuming keeps the checkpoint's "
                        f"{cfg.train.batch_size}")
    if epochs is not None:
        cfg.train.epochs = epochs
    if episodes is not None and episodes != cfg.episodes:
        raise UserError(f"--resume: '{out}' was trained on episodes {cfg.episodes or 'all'}; "
                        "resuming keeps them")
    return cfg


@dataclass
class _Run:
    """One training run: its data, network, optimiser, random states and position."""

    cfg: RunConfig
    out: Path
    dev: torch.device
    data: TrainingSet
    n_episodes: int
    model: ConditionalUnet1D
    ema: EMA
    opt: torch.optim.Optimizer
    tgen: torch.Generator
    rng: np.random.Generator
    normalizer: Normalizer
    epoch: int = 0
    step: int = 0
    part: _EpochPart | None = None
    last_save: float = 0.0  # perf_counter of the last save (the time-based mid-epoch saves)

    @classmethod
    def start(cls, cfg: RunConfig, ds: DatasetReader, out: Path, dev, *, resume: bool) -> "_Run":
        tc = cfg.train
        data = TrainingSet(ds, horizon=cfg.model.horizon, stride=cfg.stride, episodes=cfg.episodes)
        n_episodes = ds.num_episodes if cfg.episodes is None else len(cfg.episodes)
        torch.manual_seed(tc.seed)      # weight initialisation
        model = ConditionalUnet1D(cfg.model).to(dev)
        ema = EMA(model, power=tc.ema_power, max_decay=tc.ema_max_decay)
        # fused: one kernel over all parameters instead of a dozen list ops (on CPU 6 → 2 ms a
        # step, ~7 % of a training step at batch 64); the same update up to float rounding
        opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, betas=tuple(tc.betas),
                                weight_decay=tc.weight_decay, fused=dev.type in ("cpu", "cuda"))
        tgen = torch.Generator(device=dev)
        tgen.manual_seed(tc.seed)
        rng = np.random.default_rng(tc.seed)
        epoch, step, part = 0, 0, None
        if resume:
            _, _, normalizer = ck.load_model(out, device="cpu")
            epoch, step, rng, part = _load_train_state(out, cfg, model, ema, opt, tgen)
        else:
            a_lo, a_hi = data.action_range()
            normalizer = Normalizer.fit(state_min=data.states.min(0), state_max=data.states.max(0),
                                        action_min=a_lo, action_max=a_hi, n_tags=len(data.tag_ids))
        return cls(cfg, out, dev, data, n_episodes, model, ema, opt, tgen, rng, normalizer, epoch, step, part,
                   time.perf_counter())

    @property
    def steps_per_epoch(self) -> int:
        return math.ceil(len(self.data) / self.cfg.train.batch_size)

    def save(self, loss: float | None, within: _EpochPart | None = None) -> None:
        tc = self.cfg.train
        status = {"epochs_done": self.epoch, "epochs_target": tc.epochs, "steps": self.step,
                  "last_epoch_loss": loss, "frames": len(self.data), "episodes": self.n_episodes,
                  "params": count_parameters(self.model)}
        if within is not None:
            status["batches_into_epoch"] = within.batches
        _save(self.out, self.cfg, self.model, self.ema, self.opt, self.normalizer, epoch=self.epoch,
              step=self.step, rng=self.rng, tgen=self.tgen, status=status, part=within)

    def figures(self, method: str, *, final_loss, seconds: float) -> dict:
        return {"method": method, "checkpoint": str(self.out), "epochs": self.epoch,
                "epochs_target": self.cfg.train.epochs, "steps": self.step, "final_loss": final_loss,
                "seconds": seconds, "frames": len(self.data), "episodes": self.n_episodes,
                "params": count_parameters(self.model), "device": str(self.dev)}

    def epochs(self, last_epoch: int, *, stop_after_steps, progress, position, desc) -> float | None:
        """Trains to `last_epoch` (or `stop_after_steps` steps of this call, mid-epoch if so),
        saving as it goes; returns the last finished epoch's loss. Ctrl-C saves first."""
        tc = self.cfg.train
        total = tc.epochs * self.steps_per_epoch
        warmup = max(1, min(tc.warmup_steps, total // 10))
        bar = tqdm(total=(last_epoch - self.epoch) * self.steps_per_epoch - (self.part.batches if self.part else 0),
                   file=sys.stderr, unit="step", desc=desc,
                   # a bar only on a terminal: in a log it would glue itself to the error: line
                   disable=not (progress and sys.stderr.isatty()), dynamic_ncols=True, position=position)
        self.model.train()
        self.last_save = time.perf_counter()
        first_step, epoch_loss, cur = self.step, None, None
        stopping = lambda: stop_after_steps is not None and self.step - first_step >= stop_after_steps  # noqa: E731
        try:
            while self.epoch < last_epoch:
                # a mid-epoch checkpoint continues its epoch: the same batch order, from its batch
                cur = self.part or _EpochPart(self.rng.permutation(len(self.data)), 0, 0.0)
                self.part = None
                if not self._batches(cur, stopping, bar, warmup=warmup, total=total, epoch_loss=epoch_loss):
                    break                   # stopped mid-epoch, just saved
                self.epoch += 1
                epoch_loss = cur.loss_sum / self.steps_per_epoch
                cur = None
                self._end_epoch(epoch_loss, last_epoch, stopping(), bar)
                if stopping():
                    break
        except KeyboardInterrupt:
            # keep what was learnt: the run resumes from the last finished batch
            self.save(epoch_loss, within=cur if cur is not None and cur.batches > 0 else None)
            bar.close()
            raise
        bar.close()
        return epoch_loss

    def _batches(self, cur: _EpochPart, stopping, bar, *, warmup: int, total: int, epoch_loss) -> bool:
        """The rest of an epoch's batches; False when it stopped part way (and saved)."""
        tc, bs, n_steps = self.cfg.train, self.cfg.train.batch_size, self.steps_per_epoch
        method_impl = make_method(self.cfg)   # configuration only: the same every epoch
        losses = torch.tensor(cur.loss_sum, device=self.dev)
        try:
            while cur.batches < n_steps and not stopping():
                idx = cur.perm[cur.batches * bs:(cur.batches + 1) * bs]
                s, a = self.data.batch(idx, self.rng, tau_tag_aug_prob=tc.tau_tag_aug_prob)
                s_t = torch.from_numpy(self.normalizer.normalize_state(s)).to(self.dev, non_blocking=True)
                a_t = torch.from_numpy(self.normalizer.normalize_action(a)).to(self.dev, non_blocking=True)
                loss = method_impl.loss(self.model, s_t, a_t, generator=self.tgen)
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                for g in self.opt.param_groups:
                    g["lr"] = tc.lr * lr_factor(self.step, warmup=warmup, total=total)
                self.opt.step()
                self.ema.update(self.model)
                self.step += 1
                cur.batches += 1
                losses += loss.detach()
                bar.update(1)
                if cur.batches < n_steps and (
                        stopping() or time.perf_counter() - self.last_save >= 60.0 * tc.checkpoint_every_minutes):
                    cur.loss_sum = float(losses)
                    self.save(epoch_loss, within=cur)
                    self.last_save = time.perf_counter()
        finally:
            cur.loss_sum = float(losses)    # what Ctrl-C saves too
        return cur.batches >= n_steps

    def _end_epoch(self, epoch_loss: float, last_epoch: int, stopping: bool, bar) -> None:
        tc = self.cfg.train
        if not math.isfinite(epoch_loss):
            kept = (f"the last checkpoint in '{self.out}' is kept" if (self.out / ck.CONFIG).is_file()
                    else "no checkpoint was saved")
            raise UserError(f"training diverged (loss {epoch_loss} in epoch {self.epoch}); {kept}; "
                            "try a lower --lr")
        bar.set_postfix(epoch=f"{self.epoch}/{tc.epochs}", loss=f"{epoch_loss:.4f}")
        if self.epoch % tc.checkpoint_every_epochs == 0 or self.epoch == last_epoch or stopping:
            self.save(epoch_loss)
            self.last_save = time.perf_counter()
