"""The seed-stacked layers are the layers they stack, the squashed Gaussian is TorchRL's TanhNormal, and a
seed's sampled actions do not depend on the seeds beside it."""

from __future__ import annotations

import contextlib
import dataclasses

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.modules import TanhNormal

from gcl.models import (CONV_IMPLS, ModelConfig, SeedBandedConv1d, SeedConv1d, SeededSampler, SeedLinear,
                        SeedWindowConv1d, SquashedNormal, make_agent_modules)

from test_ppo import N, Specs, observations

LOW, HIGH = torch.tensor([-1.0, -3.14]), torch.tensor([2.0, 3.14])


def test_seed_layers_compute_each_seed_s_own_layer():
    torch.manual_seed(0)
    convs = [nn.Conv1d(4, 6, 5, stride=2, padding=2) for _ in range(3)]
    linears = [nn.Linear(7, 5) for _ in range(3)]
    x = torch.randn(3, 10, 4, 45)  # [S, n, C_in, L]
    out = SeedConv1d(convs)(x.transpose(0, 1).reshape(10, 3 * 4, 45))  # seed s: channels 4s..4s+3 in, 6s..6s+5 out
    assert out.shape == (10, 3 * 6, 23)
    for s, conv in enumerate(convs):
        torch.testing.assert_close(out.reshape(10, 3, 6, 23)[:, s], conv(x[s]), rtol=1e-5, atol=1e-5)
    windows = SeedWindowConv1d(convs)(x.transpose(-1, -2))  # channels last: [S, n, L, C_in] -> [S, n, L_out, C_out]
    assert windows.shape == (3, 10, 23, 6)
    for s, conv in enumerate(convs):
        torch.testing.assert_close(windows[s].transpose(-1, -2), conv(x[s]), rtol=1e-5, atol=1e-5)
    for tile in (1, 4, 7, None):  # tiles of 1, 4 (the last cropped: 6 x 4 > 23), 6 (evened out), the whole signal
        banded = SeedBandedConv1d(convs, in_length=45, tile=tile)(x.flatten(2))  # flat: [S, n, C_in * L] -> [S, n, C_out * L_out]
        assert banded.shape == (3, 10, 6 * 23)
        for s, conv in enumerate(convs):
            torch.testing.assert_close(banded[s].reshape(10, 6, 23), conv(x[s]), rtol=1e-5, atol=1e-5)
    y = torch.randn(3, 10, 7)
    for layers in (linears, [nn.Linear(7, 1) for _ in range(3)]):  # one output: the row-wise product
        out = SeedLinear(layers)(y)
        for s, layer in enumerate(layers):
            torch.testing.assert_close(out[s], layer(y[s]), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs a CUDA device"))])
@pytest.mark.parametrize("tile", [4, None])
def test_a_compiled_banded_conv_gets_the_eager_gradients(device, tile):
    """``torch.compile`` (dynamo + AOTAutograd) traces the banded matrix's construction, so a compiled
    update trains the conv weights: a custom ``autograd.Function`` here once got zero weight gradients
    under ``torch.compile`` on CUDA (not on the CPU)."""
    torch.manual_seed(0)
    conv = SeedBandedConv1d([nn.Conv1d(2, 4, 5, stride=2, padding=2) for _ in range(2)], in_length=30, tile=tile)
    conv = conv.to(device)
    x, r = torch.randn(2, 8, 2 * 30, device=device), torch.randn(2, 8, 4 * 15, device=device)
    grads = []
    for forward in (conv, torch.compile(conv, backend="aot_eager")):
        conv.zero_grad(set_to_none=True)
        (forward(x) * r).sum().backward()
        grads.append((conv.weight.grad.clone(), conv.bias.grad.clone()))
    (weight, bias), (weight_compiled, bias_compiled) = grads
    assert weight.abs().amin() > 0
    assert torch.equal(weight_compiled, weight) and torch.equal(bias_compiled, bias)


def test_squashed_normal_is_torchrl_s_tanh_normal():
    torch.manual_seed(0)
    loc, scale = torch.randn(256, 2), torch.rand(256, 2) + 0.1
    ours, theirs = SquashedNormal(loc, scale, LOW, HIGH), TanhNormal(loc, scale, low=LOW, high=HIGH)
    action = theirs.sample()
    inside = ((action - LOW) / (HIGH - LOW) - 0.5).abs().amax(-1) < 0.4999  # away from the float-saturated edge
    torch.testing.assert_close(ours.log_prob(action)[inside], theirs.log_prob(action)[inside], rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(ours.deterministic_sample, theirs.deterministic_sample)
    draws = theirs.sample((4000,))
    monte_carlo = -theirs.log_prob(draws).mean(0)
    assert (ours.entropy() - monte_carlo).abs().mean() < 0.02  # the quadrature is the expectation MC estimates
    sample = ours.rsample()
    assert ((sample >= LOW) & (sample <= HIGH)).all()


@pytest.mark.parametrize("conv_impl", CONV_IMPLS)
def test_a_seed_s_actions_do_not_depend_on_the_seeds_beside_it(conv_impl):
    small = ModelConfig(conv_channels=(4,), hidden=(16,), conv_impl=conv_impl)

    def init(seed):
        @contextlib.contextmanager
        def seeded():
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                yield
        return seeded

    td = observations(torch.Generator().manual_seed(1))
    alone, _ = make_agent_modules(small, Specs, [init(7)])
    both, _ = make_agent_modules(small, Specs, [init(3), init(7)])
    act_alone = SeededSampler(alone, [torch.Generator().manual_seed(11)])(td.clone())
    act_both = SeededSampler(both, [torch.Generator().manual_seed(5), torch.Generator().manual_seed(11)])(
        TensorDict({k: torch.cat([td[k], td[k]]) for k in td.keys()}, [2 * N]))
    for key in ("loc", "action", "action_log_prob"):
        if conv_impl in ("windows", "banded"):  # batched matmuls: bit for bit
            assert torch.equal(act_both[key][N:], act_alone[key]), key
        else:  # oneDNN's grouped conv of two groups rounds differently from one group on some CPUs
            # (AVX2 EPYC: 7e-10 in loc), bit for bit on others
            torch.testing.assert_close(act_both[key][N:], act_alone[key], rtol=1e-5, atol=1e-6, msg=key)
    assert not torch.equal(act_both["action"][:N], act_alone["action"])


def test_a_batch_that_is_not_seed_major_is_an_error():
    actor, _ = make_agent_modules(ModelConfig(conv_channels=(4,), hidden=(16,)), Specs, [torch.random.fork_rng] * 2)
    with pytest.raises(ValueError, match="not seed-major over 2 seeds"):
        actor(observations(torch.Generator().manual_seed(0))[:3])


@pytest.mark.parametrize("conv_impl, conv_tile", [(impl, 8) for impl in CONV_IMPLS if impl != "grouped"]
                         + [("banded", None)])  # one tile: the padding folded into the matrix
def test_the_conv_implementations_are_one_network(conv_impl, conv_tile):
    """``model.conv_impl`` changes how the convs run, not the function: the same seed's networks agree, in their
    outputs and their gradients, and a checkpoint of one loads into the other."""
    cfg = ModelConfig(conv_channels=(4, 8), hidden=(16,))
    nets = {}
    for impl in ("grouped", conv_impl):
        torch.manual_seed(0)
        nets[impl] = make_agent_modules(dataclasses.replace(cfg, conv_impl=impl, conv_tile=conv_tile), Specs())
    assert nets["grouped"][0].state_dict().keys() == nets[conv_impl][0].state_dict().keys()
    td = observations(torch.Generator().manual_seed(3))
    outputs, grads = {}, {}
    for impl, (actor, critic) in nets.items():
        out = critic(actor(td.clone()))
        out["state_value"].sum().add(out["loc"].square().sum()).backward()
        outputs[impl] = out
        grads[impl] = [p.grad for p in [*actor.parameters(), *critic.parameters()]]
    for key in ("loc", "scale", "state_value"):
        torch.testing.assert_close(outputs[conv_impl][key], outputs["grouped"][key], rtol=1e-5, atol=1e-5)
    for a, b in zip(grads[conv_impl], grads["grouped"]):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    nets[conv_impl][1].load_state_dict(nets["grouped"][1].state_dict())
