"""The CPU trunk's convolution without torch's private kernel: policies/inference.py calls
ATen's direct kernel (`torch._C._nn.thnn_conv2d`) only where this torch has it and a probe
call agrees with F.conv2d; else the public F.conv2d. Both give the same trajectories."""
import os

import numpy as np
import pytest
import torch

from policies import features, inference
from policies.inference import CpuTrunk, Policy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = os.path.join(ROOT, "models", "policies", "reach_flow")

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::torch.jit.TracerWarning")


def _spy(monkeypatch):
    """Counts the calls of the fast path (it is this torch's kernel: see the first test)."""
    kernel, calls = inference._fast_conv2d, []

    def counted(*args):
        calls.append(1)
        return kernel(*args)

    monkeypatch.setattr(inference, "_fast_conv2d", counted)
    return calls


def test_this_torch_takes_the_fast_path():
    """The torch this project pins has the kernel: the comparisons below compare two paths."""
    assert inference._fast_conv2d is getattr(torch._C._nn, "thnn_conv2d")


def test_a_torch_without_the_kernel_or_with_another_signature_gets_the_public_call(monkeypatch):
    monkeypatch.delattr(torch._C._nn, "thnn_conv2d")
    assert inference._direct_conv2d() is None
    monkeypatch.setattr(torch._C._nn, "thnn_conv2d", lambda x, w, k, b, s, p, extra: x, raising=False)
    assert inference._direct_conv2d() is None                 # a changed signature: TypeError
    monkeypatch.setattr(torch._C._nn, "thnn_conv2d", lambda *args: torch.zeros(1, 3, 1, 7))
    assert inference._direct_conv2d() is None                 # other numbers: not taken


@pytest.mark.parametrize("batch", [1, 3])
def test_the_cpu_trunk_computes_the_same_with_the_fallback(monkeypatch, batch):
    """The shipped reach policy's trunk, eager, with each path."""
    policy = Policy.load(SHIPPED, seed=0, jit=False)
    torch.manual_seed(0)
    x, film = torch.randn(batch, policy.action_dim, policy.horizon), torch.randn(batch, policy.model.trunk.film_dim)
    trunk = CpuTrunk(policy.model.trunk).eval()
    with torch.inference_mode():
        calls = _spy(monkeypatch)
        fast = trunk(x, film)
        assert calls, "the fast path was not taken"
        monkeypatch.setattr(inference, "_fast_conv2d", None)
        public = trunk(x, film)
        ref = policy.model.trunk(x, film)
    torch.testing.assert_close(public, fast, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(public, ref, rtol=1e-5, atol=1e-5)


def test_the_shipped_policy_predicts_the_same_trajectory_with_the_fallback(monkeypatch):
    """Full Policy.predict of the shipped reach policy (flow:20, traced and scripted as
    inference runs it), with the private kernel and with the fallback forced, from the
    same state and noise seed."""
    state = np.random.default_rng(3).normal(size=features.state_dim(1))
    calls = _spy(monkeypatch)
    fast = Policy.load(SHIPPED, seed=7).predict(state)
    assert calls, "the fast path was not taken"
    monkeypatch.setattr(inference, "_fast_conv2d", None)
    public = Policy.load(SHIPPED, seed=7).predict(state)
    assert fast.shape == public.shape == (32, 13) and np.isfinite(public).all()
    np.testing.assert_allclose(public, fast, rtol=1e-5, atol=1e-5)
