"""Policy inference: load a checkpoint, predict a trajectory from an encoded state.

    policy = Policy.load("ckpt/", sampler="flow:20")
    policy.check_compatible(tag_ids)              # UserError if the scenario does not fit
    a = policy.predict(state)                     # (32, 13) float64, relative (features.py)
    cmds = features.decode_action(a, state)       # absolute poses + γ for the stitcher

Speed on one CPU thread (what the paper's C++ runtime is compared with): the FiLM
coefficients of every step of the sampler are computed in one product (their timestep part
is cached per sampler), and only the convolutional trunk runs per step, traced and frozen
with torch.jit (about 2× faster than eager PyTorch at batch 1: it removes the Python
overhead of ~100 small ops); on CPU the trunk is first rebuilt as CpuTrunk, which calls the
convolution kernel directly where this torch exposes it (_direct_conv2d; else F.conv2d, the
same numbers), and runs the convolutions of its 8-step levels as one matrix product each in
the orientation MKL is fast at (SHORT_OUTPUT; ~20 % of a network evaluation).
The sampler's steps over that trunk are scripted too, as one call (its plan's
steps_module). Tracing falls back to eager mode where torch.jit fails.
"""
from __future__ import annotations

import copy
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from common.errors import UserError
from policies import checkpoint as ck
from policies import features
from policies.config import RunConfig
from policies.device import torch_device
from policies.methods import make_method, parse_sampler
from policies.model import ConditionalUnet1D, UNetTrunk, unet_forward
from policies.normalizer import Normalizer


def _direct_conv2d():
    """ATen's direct CPU convolution kernel (`thnn_conv2d`, private), when this torch has it
    and it computes what F.conv2d does; else None, and _Conv calls F.conv2d (public, the
    same kernel behind its dispatch layers: ~1.3 µs more a call). Private torch names may
    go or change between releases (LeRobot pins an older torch), so the kernel is only
    taken after a probe call on fixed numbers (no draw from torch's generator at import)."""
    kernel = getattr(getattr(torch._C, "_nn", None), "thnn_conv2d", None)
    if kernel is None:
        return None
    x = torch.linspace(-1.0, 1.0, 2 * 7).reshape(1, 2, 1, 7)
    w = torch.linspace(-0.5, 0.7, 3 * 2 * 3).reshape(3, 2, 1, 3)
    b = torch.tensor([0.1, -0.2, 0.3])
    try:
        with torch.inference_mode():
            got = kernel(x, w, [1, 3], b, [1, 1], [0, 1])
            ok = torch.allclose(got, F.conv2d(x, w, b, (1, 1), (0, 1)), rtol=1e-5, atol=1e-6)
    except Exception:           # noqa: BLE001 - another signature: the public call
        return None
    return kernel if ok else None


# The fast path, read at each call (and so at tracing): tests set it to None to force
# the public fallback.
_fast_conv2d = _direct_conv2d()


# Output lengths up to this many steps (the U-Net's 8-step levels at the paper's horizon 32)
# are convolved as (B·L_out, C_in·k) @ (C_in·k, C_out): in ATen's own orientation,
# (C_out, C_in·k) @ (C_in·k, L_out), MKL's sgemm takes ~4× as long for so few columns
# (a 64-channel, kernel-5 conv at 8 steps and batch 1: 31 µs, against 17.5 µs so);
# at 16 steps and more ATen's direct kernel is the faster one. A rule on the shape rather
# than a timing, so that a trial reruns with the same arithmetic.
SHORT_OUTPUT = 8


class _Conv(nn.Module):
    """A Conv1d run as a (1, k) 2-D convolution through ATen's direct CPU kernel (where
    _direct_conv2d finds it; else F.conv2d), or, for short outputs, as one matrix product
    over the unfolded input (SHORT_OUTPUT).

    Same arithmetic as F.conv1d (which wraps the direct kernel on CPU), minus the
    view/dispatch layers around it: ~1.3 µs per call, 32 calls per network evaluation.
    """

    def __init__(self, conv: nn.Conv1d):
        super().__init__()
        self.register_buffer("weight", conv.weight.detach().unsqueeze(2).contiguous())
        self.register_buffer("bias", conv.bias.detach().clone())
        # (C_in·k, C_out): the weight as the short-output product reads it
        self.register_buffer("weight_t", conv.weight.detach().flatten(1).t().contiguous())
        self.kernel = [1, conv.kernel_size[0]]
        self.stride = [1, conv.stride[0]]
        self.padding = [0, conv.padding[0]]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k, s, p = self.kernel[1], self.stride[1], self.padding[1]
        if (x.shape[-1] + 2 * p - k) // s + 1 <= SHORT_OUTPUT:
            return self._short(x, k, s, p)
        if _fast_conv2d is not None:
            return _fast_conv2d(x, self.weight, self.kernel, self.bias, self.stride, self.padding)
        return F.conv2d(x, self.weight, self.bias, self.stride, self.padding)

    def _short(self, x: torch.Tensor, k: int, s: int, p: int) -> torch.Tensor:
        # No shape read here: the tracer keeps each read as ops (size, NumToTensor, mul,
        # Int; 8 graph nodes a call, ~5 % of a network evaluation); matmul folds the
        # leading dimensions into the same (B·L_out, C_in·k) @ (C_in·k, C_out) product.
        cols = F.pad(x, (p, p)).unfold(3, k, s)                   # (B, C_in, 1, L_out, k)
        rows = cols.permute(0, 2, 3, 1, 4).flatten(3)             # (B, 1, L_out, C_in·k)
        out = torch.matmul(rows, self.weight_t).add_(self.bias)   # (B, 1, L_out, C_out)
        return out.permute(0, 3, 1, 2)                            # (B, C_out, 1, L_out)


class _ConvTranspose(nn.Module):
    """A ConvTranspose1d run as a (1, k) 2-D transposed convolution (the layout of _Conv)."""

    def __init__(self, conv: nn.ConvTranspose1d):
        super().__init__()
        self.register_buffer("weight", conv.weight.detach().unsqueeze(2).contiguous())
        self.register_buffer("bias", conv.bias.detach().clone())
        self.stride = (1, conv.stride[0])
        self.padding = (0, conv.padding[0])
        self.output_padding = (0, conv.output_padding[0])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.conv_transpose2d(x, self.weight, self.bias, stride=self.stride,
                                  padding=self.padding, output_padding=self.output_padding)


def _direct_convs(module: nn.Module) -> None:
    """Replace, in place, every 1-D (transposed) convolution below `module` by its 2-D call."""
    for name, child in module.named_children():
        if isinstance(child, nn.Conv1d):
            setattr(module, name, _Conv(child))
        elif isinstance(child, nn.ConvTranspose1d):
            setattr(module, name, _ConvTranspose(child))
        else:
            _direct_convs(child)


class CpuTrunk(nn.Module):
    """UNetTrunk for CPU inference: a copy of a trained trunk whose convolutions run on
    (B, C, 1, L) tensors, so that each goes straight to ATen's kernel (about 10 % faster at
    batch 1). Same weights and operations in the same order (unet_forward); tests check it
    matches the original."""

    def __init__(self, trunk: UNetTrunk):
        super().__init__()
        self.trunk = copy.deepcopy(trunk).requires_grad_(False)
        _direct_convs(self.trunk)

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        return unet_forward(self.trunk, x.unsqueeze(2), film[:, :, None, None]).squeeze(2)


class _Film:
    """FiLM coefficients of sampler step i for the batch: cached timestep part + state part.

    Summed for all steps at once for small batches (one op less per step); step by step for
    large ones, where the (steps × batch × 1280) table would take hundreds of MB.
    """

    def __init__(self, time_part: torch.Tensor, state_part: torch.Tensor):
        self.time_part, self.state_part = time_part, state_part
        small = time_part.shape[0] * state_part.numel() <= 1 << 22
        self.table = time_part + state_part[None] if small else None

    def __getitem__(self, i: int) -> torch.Tensor:
        if self.table is not None:
            return self.table[i]
        return self.time_part[i] + self.state_part


def _traced(module: nn.Module, example: tuple):
    """`module` traced and frozen with torch.jit, or itself where torch.jit fails (eager
    mode computes the same)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # torch.jit is deprecated, still fastest here
            return torch.jit.freeze(torch.jit.trace(module.eval(), example, check_trace=False))
    except Exception:           # noqa: BLE001 - any jit failure: eager is correct too
        return module


def _compiled_steps(plan, trunk: nn.Module, example: tuple):
    """The sampler's steps (plan.steps_module) scripted whole over the traced trunk, then
    frozen (a frozen module cannot be a submodule, so the trunk is frozen with them): one
    call runs every step, with no Python between them and the GIL released throughout.
    Beside a simulation thread, an inference thread waited for the GIL at each of flow:20's
    steps (~105 ms an inference against ~33 ms alone; docs/performance.md §Policy inference).
    The eager steps where torch.jit fails."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            traced = torch.jit.trace(trunk.eval(), example, check_trace=False)
            return torch.jit.freeze(torch.jit.script(plan.steps_module(traced).eval()))
    except Exception:           # noqa: BLE001
        return plan.steps_module(trunk)


class Policy:
    def __init__(self, cfg: RunConfig, model: ConditionalUnet1D, normalizer: Normalizer, *,
                 sampler: str | None = None, device: str = "cpu", seed: int | None = None,
                 jit: bool = True, threads: int | None = 1):
        if threads is not None:
            # batch-1 inference gains nothing from a second thread here (measured 13.6 vs
            # 13.4 ms for flow:20) and spinning OpenMP threads slow it badly when the
            # simulation keeps the other core busy; torch's setting is process-wide
            if threads < 1:
                raise UserError(f"threads {threads}: expected a positive integer or None")
            torch.set_num_threads(int(threads))
        self.device = torch_device(device)
        cfg.validate("policy configuration")  # state_dim follows tag_ids, and so on
        self.cfg, self.normalizer = cfg, normalizer
        self.model = model.to(self.device).eval().requires_grad_(False)
        self._method = make_method(cfg)
        self._jit = jit
        self._traced: dict[int, object] = {}      # batch → the traced trunk
        self._steps: dict[tuple, object] = {}     # (sampler, batch) → its traced loop
        self.generator = torch.Generator(device=self.device)
        self.reseed(seed)
        self._names = features.state_names(cfg.tag_ids)
        self.sampler = sampler or cfg.default_sampler

    def reseed(self, seed: int | None) -> None:
        """Restart the sampling noise from `seed` (None: a random one), e.g. at each
        evaluation trial, so a trial's seed fixes the policy's noise as well as its scene."""
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(int(seed))

    @classmethod
    def load(cls, ckpt: str | Path, *, sampler: str | None = None, device: str = "cpu",
             seed: int | None = None, jit: bool = True, threads: int | None = 1) -> "Policy":
        """Load a checkpoint directory written by `run.py train`.

        sampler: one of the checkpoint method's samplers, e.g. 'flow:20', 'ddim:20'
        (default: the method's first, policies/methods); seed: of the sampling noise (None:
        random); threads: torch CPU threads to use (process-wide; None leaves torch's
        setting).
        """
        torch_device(device)            # before the checkpoint is read
        cfg, model, normalizer = ck.load_model(ckpt, device=device)
        return cls(cfg, model, normalizer, sampler=sampler, device=device, seed=seed, jit=jit,
                   threads=threads)

    # -- description ------------------------------------------------------------------
    method = property(lambda self: self.cfg.method)
    tag_ids = property(lambda self: list(self.cfg.tag_ids))
    state_dim = property(lambda self: self.cfg.model.state_dim)
    horizon = property(lambda self: self.cfg.model.horizon)
    action_dim = property(lambda self: self.cfg.model.action_dim)
    step_dt = property(lambda self: self.cfg.stride / self.cfg.fps)

    @property
    def sampler(self) -> str:
        return self._sampler

    @sampler.setter
    def sampler(self, spec: str) -> None:
        kind, steps = parse_sampler(spec, self.cfg)
        plan = self._method.plan(kind, steps)
        with torch.inference_mode():
            self._time_part = self.model.film_time_part(plan.net_times.to(self.device))
        self._plan, self._sampler = plan, f"{kind}:{steps}" if kind != "supervised" else kind

    def check_compatible(self, tag_ids: Sequence[int], *, task_name: str | None = None,
                         against: str = "the scenario") -> None:
        """Raise UserError unless the tags (and task, if given) of `against` (what the policy
        is to run on, named in the error: the scenario, a dataset) fit the checkpoint."""
        tag_ids = [int(t) for t in tag_ids]
        if len(tag_ids) != len(self.cfg.tag_ids):
            raise UserError(f"policy trained with {len(self.cfg.tag_ids)} tag(s) "
                            f"{self.cfg.tag_ids} (a state of {self.state_dim} numbers), "
                            f"{against} has {len(tag_ids)} tag(s) {tag_ids} (a state of "
                            f"{features.state_dim(len(tag_ids))})")
        if tag_ids != self.cfg.tag_ids:
            raise UserError(f"policy trained with tags {self.cfg.tag_ids}, {against} has "
                            f"{tag_ids}: same count, but the state order would differ")
        if task_name is not None and task_name != self.cfg.task_name:
            raise UserError(f"policy trained on task {self.cfg.task_name!r}, {against} is "
                            f"{task_name!r}")

    # -- inference --------------------------------------------------------------------
    def _eager_trunk(self):
        """The trunk as inference runs it before tracing: CpuTrunk on the CPU."""
        return CpuTrunk(self.model.trunk).eval() if self.device.type == "cpu" else self.model.trunk

    def _trunk(self, batch: int):
        if not self._jit:
            return self.model.trunk
        if batch not in self._traced:
            x = torch.zeros(batch, self.action_dim, self.horizon, device=self.device)
            film = torch.zeros(batch, self.model.trunk.film_dim, device=self.device)
            self._traced[batch] = _traced(self._eager_trunk(), (x, film))
        return self._traced[batch]

    def _sample(self, film: _Film, batch: int) -> torch.Tensor:
        """The sampler's output z (batch, action_dim, horizon) for this FiLM."""
        shape = (batch, self.action_dim, self.horizon)
        draws = self._plan.draw(shape, generator=self.generator, device=self.device)
        if not self._jit or film.table is None:  # eager, or a batch too large for one table
            return self._plan.loop(self._trunk(batch), film, *draws)
        key = (self._sampler, batch)
        if key not in self._steps:
            self._steps[key] = _compiled_steps(self._plan, self._eager_trunk(),
                                               (torch.zeros(shape, device=self.device), film.table[0]))
        return self._steps[key](film.table, *draws)

    def _check_states(self, s: np.ndarray) -> None:
        if s.shape[-1] != self.state_dim:
            raise UserError(f"state of dimension {s.shape[-1]}: this policy expects "
                            f"{self.state_dim} (20 + 10 × {len(self.cfg.tag_ids)} tag(s)); "
                            "encode it with policies.features.encode_state")
        bad = ~np.isfinite(s)
        if bad.any():
            cols = sorted({self._names[j] for j in np.argwhere(bad)[:, -1]})
            raise UserError(f"state holds NaN or inf in {cols[:5]}: refusing to predict "
                            "(check the tag detections and commands)")

    def predict_batch(self, states: np.ndarray) -> np.ndarray:
        """(B, state_dim) → (B, horizon, 13) float64 relative trajectories."""
        s = np.asarray(states, dtype=np.float64)
        if s.ndim != 2:
            raise UserError(f"states of shape {s.shape}: expected (batch, {self.state_dim})")
        self._check_states(s)
        sn = self.normalizer.normalize_state(s)
        with torch.inference_mode():
            st = torch.from_numpy(sn).to(self.device)
            z = self._sample(_Film(self._time_part, self.model.film_state_part(st)), len(s))
            a = z.transpose(1, 2).to("cpu").numpy().astype(np.float64)
        a = self.normalizer.unnormalize_action(a)
        if not np.all(np.isfinite(a)):
            raise UserError("the network produced a non-finite trajectory for this state "
                            "(far outside the training data?); refusing to return it")
        return a

    def predict(self, state: np.ndarray) -> np.ndarray:
        """(state_dim,) encoded state → (horizon, 13) float64 relative trajectory."""
        s = np.asarray(state, dtype=np.float64)
        if s.ndim != 1:
            raise UserError(f"state of shape {s.shape}: expected ({self.state_dim},); use "
                            "predict_batch for several states")
        return self.predict_batch(s[None])[0]

    @property
    def latency_sampler(self) -> str:
        """The sampler whose paper inference time delays this policy's trajectories in a
        trial (policies.methods.paper_latency_s): its own."""
        return self._sampler

    def predict_commands(self, state: np.ndarray) -> dict[str, np.ndarray]:
        """predict + features.decode_action: absolute poses (wxyz) and γ per step."""
        return features.decode_action(self.predict(state), state)


def load_policy(spec: str | Path, *, sampler: str | None = None, seed: int | None = None):
    """The policy `--policy` names: a checkpoint directory written by `run.py train`, or
    `lerobot:<dir>`, a LeRobot pretrained policy trained on the policy's view of a dataset
    (policies/lerobot_peer.py, docs/lerobot.md). Both answer Policy's interface."""
    from policies import lerobot_peer

    if lerobot_peer.is_lerobot_policy(str(spec)):
        if sampler is not None:
            raise UserError(f"--sampler {sampler}: a LeRobot policy samples as its own config says "
                            "(num_inference_steps); leave --sampler out")
        return lerobot_peer.LeRobotPolicy(str(spec)[len(lerobot_peer.PREFIX):], seed=seed)
    return Policy.load(spec, sampler=sampler, seed=seed)
