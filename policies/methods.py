"""The three training methods on one network, and the sampler specifications.

Sampler specs: 'flow:N' (Flow Matching, N Euler steps), 'ddpm:N' and 'ddim:N' (on a DDPM
checkpoint, N ≤ its 100 training steps), 'supervised'.
"""
from __future__ import annotations

from common.errors import UserError
from policies.config import RunConfig

# which sampler kinds each training method supports
SAMPLERS = {"flow": ("flow",), "ddpm": ("ddpm", "ddim"), "supervised": ("supervised",)}


def make_method(cfg: RunConfig):
    if cfg.method == "flow":
        from policies.flow import FlowMatching
        return FlowMatching(cfg)
    if cfg.method == "ddpm":
        from policies.ddpm import DDPM
        return DDPM(cfg)
    if cfg.method == "supervised":
        from policies.supervised import Supervised
        return Supervised(cfg)
    raise UserError(f"method {cfg.method!r}: expected flow, ddpm or supervised")


def parse_sampler(spec: str, cfg: RunConfig) -> tuple[str, int]:
    """'ddim:20' → ('ddim', 20), checked against the checkpoint's method."""
    if not isinstance(spec, str) or not spec:
        raise UserError(f"sampler {spec!r}: expected flow:N, ddpm:N, ddim:N or supervised")
    kind, _, n = spec.strip().lower().partition(":")
    allowed = SAMPLERS[cfg.method]
    if kind not in ("flow", "ddpm", "ddim", "supervised"):
        raise UserError(f"sampler {spec!r}: expected flow:N, ddpm:N, ddim:N or supervised")
    if kind not in allowed:
        want = " or ".join(f"{k}:N" if k != "supervised" else k for k in allowed)
        raise UserError(f"sampler {spec!r} does not fit a {cfg.method} checkpoint: "
                        f"expected {want}")
    if kind == "supervised":
        if n:
            raise UserError(f"sampler {spec!r}: 'supervised' takes no step count")
        return kind, 1
    limit = cfg.diffusion.train_steps if kind in ("ddpm", "ddim") else 1000
    try:
        steps = int(n)
    except ValueError:
        steps = -1
    if not 1 <= steps <= limit:
        raise UserError(f"sampler {spec!r}: expected {kind}:N with N an integer in 1..{limit}")
    return kind, steps
