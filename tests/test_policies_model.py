"""U-Net size and structure, the fast CPU trunk, the method registry, and the samplers'
arithmetic."""
import math

import numpy as np
import pytest
import torch

import run
from common.errors import UserError
from policies import methods
from policies.config import ModelConfig, RunConfig
from policies import inference
from policies.inference import CpuTrunk
from policies.methods.ddpm import DDPM, make_betas
from policies.methods.flow import FlowMatching
from policies.model import ConditionalUnet1D, count_parameters


def _model(**kw):
    torch.manual_seed(0)
    return ConditionalUnet1D(ModelConfig(**kw)).eval()


def test_parameter_count_for_one_tag_matches_the_paper():
    m = _model()                                     # state 30 (one tag), action 13
    n = count_parameters(m)
    assert n == 666_373
    assert abs(n - 666_029) / 666_029 < 0.10         # the paper's Table I, within 10 %
    # sized from the scenario: each tag adds 10 state numbers, each feeding every FiLM row
    assert count_parameters(_model(state_dim=50)) == n + 20 * m.trunk.film_dim


def test_forward_equals_cached_conditioning_plus_trunk():
    m = _model()
    z, s = torch.randn(2, 32, 13), torch.randn(2, 30)
    t = torch.tensor([3.0, 57.0])
    with torch.no_grad():
        full = m(z, t, s)
        film = m.conditioning(t, s)                   # (S=2, B=2, F)
        for i in range(2):
            part = m.trunk(z[i:i + 1].transpose(1, 2), film[i, i:i + 1]).transpose(1, 2)
            assert torch.allclose(part, full[i:i + 1], atol=1e-5)
    assert full.shape == z.shape


@pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::torch.jit.TracerWarning")
@pytest.mark.parametrize("batch", [1, 3])
def test_cpu_trunk_matches_the_trained_trunk(batch):
    m = _model()
    x, film = torch.randn(batch, 13, 32), torch.randn(batch, m.trunk.film_dim)
    with torch.inference_mode():
        ref = m.trunk(x, film)
        fast = CpuTrunk(m.trunk).eval()
        traced = torch.jit.freeze(torch.jit.trace(fast, (x, film), check_trace=False))
        assert torch.allclose(fast(x, film), ref, atol=1e-5)
        assert torch.allclose(traced(x, film), ref, atol=1e-5)


@pytest.mark.parametrize("cin,cout,k,stride,length", [
    (64, 64, 5, 1, 8), (128, 64, 1, 1, 8), (64, 64, 3, 2, 16),   # short outputs: one product
    (64, 64, 5, 1, 16), (13, 32, 5, 1, 32)])                     # ATen's direct kernel
@pytest.mark.parametrize("batch", [1, 4])
def test_each_conv_path_computes_the_conv1d(cin, cout, k, stride, length, batch):
    torch.manual_seed(1)
    conv = torch.nn.Conv1d(cin, cout, k, stride=stride, padding=k // 2)
    fast = inference._Conv(conv)
    x = torch.randn(batch, cin, length)
    short = (length + 2 * (k // 2) - k) // stride + 1 <= inference.SHORT_OUTPUT
    with torch.inference_mode():
        got = fast(x.unsqueeze(2)).squeeze(2)
        assert torch.allclose(got, conv(x), atol=1e-5)
    assert short == (length <= 8 or stride == 2)


def _cfg(method, prediction="sample"):
    cfg = RunConfig(method=method, task_name="t", tag_ids=[0], model=ModelConfig())
    cfg.diffusion.prediction = prediction
    return cfg


def test_squared_cosine_schedule():
    b = make_betas(100, "squaredcos_cap_v2")
    assert b.shape == (100,) and np.all((b > 0) & (b <= 0.999)) and np.all(np.diff(b) > 0)
    acp = np.cumprod(1 - b)
    assert acp[0] > 0.999 and acp[-1] < 1e-3


def _oracle_run(plan, target, velocity):
    """Run a plan with the exact network of a one-point data distribution."""
    film = plan.net_times[:, None, None].repeat(1, 1, 4)      # the trunk reads its step time
    trunk = lambda z, f: velocity(z, f[:, 0].view(-1, 1, 1))  # noqa: E731
    g = torch.Generator().manual_seed(0)
    return plan.run(trunk, film, target.shape, generator=g, device="cpu")


def test_every_sampler_reaches_a_point_distribution_with_the_exact_network():
    target = torch.rand(1, 13, 32) * 1.6 - 0.8           # inside the clip range [-1, 1]
    flow = FlowMatching(_cfg("flow"))
    # flow: the optimal velocity towards one point is (x* − z) / (1 − t)
    vel = lambda z, tt: (target - z) / (1 - tt / flow.time_scale)  # noqa: E731
    for n in (1, 4, 20):
        assert torch.allclose(_oracle_run(flow.plan("flow", n), target, vel), target, atol=1e-5)
    ddpm = DDPM(_cfg("ddpm", "epsilon"))
    acp = torch.tensor(ddpm.alphas_cumprod, dtype=torch.float32)
    # diffusion: the optimal noise prediction is (z − √ᾱ x*) / √(1 − ᾱ) ...
    eps = lambda z, tt: (z - acp[tt.long()].sqrt() * target) / (1 - acp[tt.long()]).sqrt()  # noqa: E731
    for kind, n in (("ddpm", 100), ("ddpm", 10), ("ddim", 20), ("ddim", 3)):
        out = _oracle_run(ddpm.plan(kind, n), target, eps)
        assert torch.allclose(out, target, atol=1e-4), (kind, n)
    # ... and the optimal clean-sample prediction is x* itself
    ddpm = DDPM(_cfg("ddpm", "sample"))
    for kind, n in (("ddpm", 100), ("ddpm", 10), ("ddim", 20), ("ddim", 3)):
        out = _oracle_run(ddpm.plan(kind, n), target, lambda z, tt: target.expand_as(z))
        assert torch.allclose(out, target, atol=1e-4), (kind, n)


@pytest.mark.parametrize("prediction", ["epsilon", "sample"])
def test_ddpm_and_ddim_steps_follow_the_textbook_formulas(prediction):
    ddpm = DDPM(_cfg("ddpm", prediction))
    acp = ddpm.alphas_cumprod
    shape = (2, 13, 32)

    def fake(z, f):            # some smooth network output that depends on the step
        return torch.tanh(z) * 0.7 + f[:, :1, None]

    for kind, n in (("ddpm", 100), ("ddpm", 25), ("ddim", 20)):
        plan = ddpm.plan(kind, n)
        film = torch.linspace(-0.5, 0.5, n)[:, None, None].repeat(1, 2, 3)
        out = plan.run(fake, film, shape, generator=torch.Generator().manual_seed(1), device="cpu")
        g = torch.Generator().manual_seed(1)
        z = torch.randn(shape, generator=g).double()
        noise = torch.randn((n, *shape), generator=g).double() if kind == "ddpm" else None
        ts = ddpm.timesteps(n)
        assert ts[0] == (n - 1) * (100 // n) and ts[-1] == 0
        for i, t in enumerate(ts):
            ab = acp[t]
            ab_prev = acp[ts[i + 1]] if i + 1 < n else 1.0
            out_ = fake(z.float(), film[i]).double()
            if prediction == "epsilon":
                e = out_
                x0 = ((z - math.sqrt(1 - ab) * e) / math.sqrt(ab)).clamp(-1, 1)
            else:                   # the network gives x0; ε is what it implies, unclipped
                e = (z - math.sqrt(ab) * out_) / math.sqrt(1 - ab)
                x0 = out_.clamp(-1, 1)
            if kind == "ddpm":      # posterior mean and "fixed small" variance (Ho et al. eq. 7)
                beta = 1 - ab / ab_prev
                mean = (math.sqrt(ab_prev) * beta / (1 - ab)) * x0 \
                    + (math.sqrt(1 - beta) * (1 - ab_prev) / (1 - ab)) * z
                var = (1 - ab_prev) / (1 - ab) * beta
                z = mean + (math.sqrt(var) * noise[i] if t > 0 else 0)
            else:                   # DDIM, η = 0 (Song et al. eq. 12), the network's ε
                z = math.sqrt(ab_prev) * x0 + math.sqrt(1 - ab_prev) * e
        assert torch.allclose(out.double(), z, atol=1e-4), (kind, n)


def test_the_registry_is_the_one_list_of_methods(tmp_path, capsys):
    assert methods.METHODS == ("ddpm", "flow", "supervised")
    assert methods.paper_samplers() == [("ddpm", "ddpm:100"), ("ddpm", "ddim:20"),
                                        ("flow", "flow:20"), ("supervised", "supervised")]
    m = _model(down_dims=(8, 16, 16), time_embed_dim=16, n_groups=4)
    state, action = torch.randn(4, 30), torch.randn(4, 32, 13)
    for name in methods.METHODS:
        cfg = RunConfig(method=name, task_name="reach", tag_ids=[0], model=m.cfg)
        cfg.validate()
        impl = methods.make_method(cfg)
        loss = impl.loss(m, state, action)
        assert loss.ndim == 0 and torch.isfinite(loss)
        for kind, steps in methods.method_class(name).samplers.items():
            assert methods.parse_sampler(methods.spec(kind, steps), cfg) == (kind, steps or 1)
            assert impl.plan(kind, steps or 1).steps == (steps or 1)
        assert methods.parse_sampler(cfg.default_sampler, cfg)[0] == \
            next(iter(methods.method_class(name).samplers))
        other = [spec.partition(":")[0] for _, spec in methods.paper_samplers()]
        other = [k for k in other if k not in methods.method_class(name).samplers]
        for kind in other:
            with pytest.raises(UserError, match=f"does not fit a {name} checkpoint"):
                methods.parse_sampler(f"{kind}:5" if kind != "supervised" else kind, cfg)
    with pytest.raises(UserError, match="method 'nope'"):
        RunConfig(method="nope", task_name="reach", tag_ids=[0], model=m.cfg).validate()
    rc = run.main(["train", "--dataset", str(tmp_path), "--method", "nope", "--out",
                   str(tmp_path / "ckpt")])      # the CLI's choices are the registry's
    assert rc != 0 and "(choose from 'ddpm', 'flow', 'supervised')" in capsys.readouterr().err


@pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::torch.jit.TracerWarning")
@pytest.mark.parametrize("method, sampler, prediction", [
    ("flow", "flow:20", None), ("ddpm", "ddpm:100", "sample"), ("ddpm", "ddpm:10", "epsilon"),
    ("ddpm", "ddim:20", "sample"), ("ddpm", "ddim:5", "epsilon"), ("supervised", "supervised", None)])
def test_the_scripted_sampler_computes_what_its_steps_in_python_do(method, sampler, prediction):
    """Inference runs a sampler's steps as one TorchScript call (no GIL between the steps);
    it gives exactly what the same steps give as a Python loop over the traced trunk."""
    from policies import features
    from policies.normalizer import Normalizer

    mcfg = ModelConfig(state_dim=features.state_dim(1), down_dims=(16, 32, 32), time_embed_dim=16, n_groups=4)
    cfg = RunConfig(method=method, task_name="t", tag_ids=[0], model=mcfg)
    if prediction:
        cfg.diffusion.prediction = prediction
    model = ConditionalUnet1D(mcfg).eval()
    state = np.random.default_rng(1).normal(size=mcfg.state_dim)
    scripted, stepped = (inference.Policy(cfg, model, Normalizer.identity(mcfg.state_dim), sampler=sampler,
                                          seed=4, threads=None) for _ in range(2))

    def python_steps(film, batch):
        shape = (batch, stepped.action_dim, stepped.horizon)
        draws = stepped._plan.draw(shape, generator=stepped.generator, device=stepped.device)
        return stepped._plan.loop(stepped._trunk(batch), film, *draws)

    stepped._sample = python_steps
    for _ in range(2):  # and the generator advances alike
        np.testing.assert_array_equal(scripted.predict(state), stepped.predict(state))
    assert isinstance(scripted._steps[(scripted.sampler, 1)], torch.jit.ScriptModule)
