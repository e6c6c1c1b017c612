"""The training methods, one module each in this package: the registry that the run config,
the CLI, the sampler parser, training, inference and the benchmark all read.

A method is a module policies/methods/<name>.py (the name is what --method, config.json and
the checkpoint's hash say) whose `METHOD` is a class with

    samplers        {kind: steps}: the sampler kinds it supports, each with the step count
                    the paper samples with (None: the kind takes no count); the first is the
                    method's default sampler
    paper_ms        {kind: ms}: the paper's inference time of each kind at those steps (its
                    C++ on an i9 CPU), which simulated trials take as the method's latency
    max_steps(cfg)  the largest step count its samplers accept for a configuration
    __init__(cfg), loss(model, state, action, *, generator), plan(kind, steps)

and whose plans (one per sampler) have `steps`, `net_times` (the network's time input at
each step) and

    draw(shape, *, generator, device)  the sampler's random inputs, (z0, noise): noise is
                    the per-step noise (steps, *shape) or an empty tensor
    loop(trunk, film, z0, noise)       the steps themselves, tensor arithmetic only (film:
                    the (steps, batch, ·) FiLM table), so inference can trace them whole
    run(trunk, film, shape, *, generator, device) = loop(trunk, film, *draw(...))

(`loop` and `run` come from the base class Plan, below.)

Adding a method is adding its module (with its tests, and docs/policies.md): nothing else
lists methods. Names are found without importing the modules, so run.py's --method choices
and RunConfig.validate cost no torch import.

Sampler specs: 'flow:N' (Flow Matching, N Euler steps), 'ddpm:N' and 'ddim:N' (on a DDPM
checkpoint, N ≤ its training steps), 'supervised'.
"""
from __future__ import annotations

import importlib
import pkgutil

from common.errors import UserError


class Plan:
    """A sampler's plan: subclasses give `steps`, `net_times`, `draw` and `steps_module`;
    `loop` and `run` are theirs through these."""

    def loop(self, trunk, film, z0, noise):
        """The steps over `trunk`, eagerly (inference scripts `steps_module` instead)."""
        return self.steps_module(trunk)(film, z0, noise)

    def run(self, trunk, film, shape, *, generator, device):
        return self.loop(trunk, film, *self.draw(shape, generator=generator, device=device))


METHODS: tuple[str, ...] = tuple(sorted(m.name for m in pkgutil.iter_modules(__path__)
                                        if not m.name.startswith("_")))


def method_class(name: str):
    """The class that --method `name` trains (UserError for a name that is not a method)."""
    if name not in METHODS:
        raise UserError(f"method {name!r}: expected one of {', '.join(METHODS)}")
    return importlib.import_module(f"{__name__}.{name}").METHOD


def make_method(cfg):
    """The method of a RunConfig, built for its configuration."""
    return method_class(cfg.method)(cfg)


def spec(kind: str, steps) -> str:
    """'ddim', 20 → 'ddim:20'; a kind without a step count is its own spec."""
    return kind if steps is None else f"{kind}:{steps}"


def default_sampler(method: str) -> str:
    kind, steps = next(iter(method_class(method).samplers.items()))
    return spec(kind, steps)


def paper_samplers() -> list[tuple[str, str]]:
    """(method, sampler spec) for every sampler kind of every method, at the paper's steps."""
    return [(name, spec(kind, steps)) for name in METHODS
            for kind, steps in method_class(name).samplers.items()]


def paper_latency_s(sampler: str) -> float:
    """The simulated inference latency of a sampler spec ('flow:20', 'ddim:10', 'supervised'):
    the paper's inference time of its kind, in proportion to its step count (each step is one
    network evaluation). A fixed figure, not this machine's time, so that a trial's seed
    reruns it exactly on any machine of the kind that ran it (docs/evaluation.md §Repeating a
    trial) and each method is delayed as on the paper's robot."""
    kind, _, n = sampler.partition(":")
    for name in METHODS:
        method = method_class(name)
        if kind in method.samplers:
            paper_steps = method.samplers[kind]
            scale = 1.0 if paper_steps is None else int(n) / paper_steps
            return round(method.paper_ms[kind] * scale / 1e3, 6)
    raise UserError(f"sampler {sampler!r}: no method has it")


def _forms(kinds) -> list[str]:
    """['ddpm:N', 'ddim:N', …] for the given {kind: steps}."""
    return [spec(k, None if steps is None else "N") for k, steps in kinds.items()]


def _syntax(kinds) -> str:
    """'ddpm:N, ddim:N, flow:N or supervised' for the given {kind: steps}."""
    forms = _forms(kinds)
    return ", ".join(forms[:-1]) + " or " + forms[-1]


def check_sampler_syntax(spec_text: str) -> None:
    """ValueError unless `spec_text` is one of the registry's sampler forms, whatever the
    checkpoint (kind:N with N ≥ 1, or a kind that takes no count)."""
    every = {k: s for name in METHODS for k, s in method_class(name).samplers.items()}
    kind, sep, n = spec_text.strip().lower().partition(":")
    ok = kind in every and ((every[kind] is None and not sep) or (every[kind] is not None and n.isdigit() and int(n) >= 1))
    if not ok:
        raise ValueError(f"expected {_syntax(every)} (N an integer ≥ 1), got {spec_text!r}")


def parse_sampler(spec_text: str, cfg) -> tuple[str, int]:
    """'ddim:20' → ('ddim', 20), checked against the checkpoint's method."""
    every = {k: s for name in METHODS for k, s in method_class(name).samplers.items()}
    if not isinstance(spec_text, str) or not spec_text:
        raise UserError(f"sampler {spec_text!r}: expected {_syntax(every)}")
    kind, _, n = spec_text.strip().lower().partition(":")
    method = method_class(cfg.method)
    if kind not in every:
        raise UserError(f"sampler {spec_text!r}: expected {_syntax(every)}")
    if kind not in method.samplers:
        raise UserError(f"sampler {spec_text!r} does not fit a {cfg.method} checkpoint: "
                        f"expected {' or '.join(_forms(method.samplers))}")
    if method.samplers[kind] is None:
        if n:
            raise UserError(f"sampler {spec_text!r}: '{kind}' takes no step count")
        return kind, 1
    limit = method.max_steps(cfg)
    try:
        steps = int(n)
    except ValueError:
        steps = -1
    if not 1 <= steps <= limit:
        raise UserError(f"sampler {spec_text!r}: expected {kind}:N with N an integer in "
                        f"1..{limit}")
    return kind, steps
