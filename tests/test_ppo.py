"""PPOAgent on the real actor/critic: it learns a one-step task, stops on NaN, and checkpoints exactly."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives.value.functional import vec_generalized_advantage_estimate

from gcl.models import ModelConfig, make_agent_modules
from gcl.ppo import PPOAgent, PPOConfig, TrainingDiverged
from gcl.seeding import SeedRNG

N = 64
SMALL = ModelConfig(conv_channels=(4,), hidden=(32,))


class Specs:
    """The BARN env's spec layout without a simulator: ``[N]`` envs, lidar 720, action (v, w)."""

    action_spec = Bounded(torch.tensor([-1.0, -3.14]).expand(N, 2), torch.tensor([2.0, 3.14]).expand(N, 2),
                          shape=(N, 2))
    observation_spec = Composite(lidar=Unbounded(shape=(N, 720)), goal=Unbounded(shape=(N, 2)),
                                 velocity=Unbounded(shape=(N, 2)), shape=(N,))


def observations(gen: torch.Generator) -> TensorDict:
    return TensorDict({
        "lidar": torch.rand(N, 720, generator=gen) * 10,
        "goal": torch.randn(N, 2, generator=gen),
        "velocity": torch.randn(N, 2, generator=gen),
    }, [N])


def one_step_batch(actor, gen) -> TensorDict:
    """``[N, 1]`` batch of one-step episodes whose reward is the commanded speed v."""
    td = observations(gen)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        actor(td)
    nxt = observations(gen)
    nxt["reward"] = td["action"][:, :1].clone()
    nxt["done"] = torch.ones(N, 1, dtype=torch.bool)
    nxt["terminated"] = nxt["done"].clone()
    td["next"] = nxt
    return td.unsqueeze(1)


def mean_speed(actor, gen) -> float:
    td = observations(gen)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return actor(td)["action"][:, 0].mean().item()


def test_actions_stay_inside_the_spec():
    torch.manual_seed(0)
    actor, _ = make_agent_modules(SMALL, Specs)
    td = observations(torch.Generator().manual_seed(1))
    td["lidar"][0] = 0.0  # touching an obstacle
    td["goal"][1] = torch.tensor([1e4, 3.0])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for _ in range(5):
            action = actor(td.clone())["action"]
            assert (action[:, 0] >= -1.0).all() and (action[:, 0] <= 2.0).all()
            assert (action[:, 1].abs() <= 3.14).all()


def test_ppo_learns_to_drive_fast():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    actor, critic = make_agent_modules(SMALL, Specs)
    agent = PPOAgent(actor, critic, PPOConfig(lr=1e-2, epochs=2, minibatch_size=N), seeds=(0,))
    before = mean_speed(actor, torch.Generator().manual_seed(7))
    for _ in range(8):
        stats = agent.update(one_step_batch(actor, gen))[0]
    after = mean_speed(actor, torch.Generator().manual_seed(7))
    assert before == pytest.approx(0.5, abs=0.05)  # the middle of [-1, 2] at initialisation
    assert after > before + 0.5, (before, after)
    assert set(stats) >= {"loss_objective", "loss_critic", "entropy", "grad_norm", "kl_approx", "lr"}


def test_critic_loss_falls_on_a_fixed_batch():
    torch.manual_seed(0)
    actor, critic = make_agent_modules(SMALL, Specs)
    batch = one_step_batch(actor, torch.Generator().manual_seed(0))
    batch["next", "reward"] = 3 * batch["goal"][..., 1:].cos()  # a function of the observation
    agent = PPOAgent(actor, critic, PPOConfig(lr=3e-3, epochs=1, minibatch_size=N), seeds=(0,))
    first = agent.update(batch.clone())[0]["loss_critic"]
    for _ in range(20):
        last = agent.update(batch.clone())[0]["loss_critic"]
    assert last < 0.5 * first


def test_nan_reward_raises_training_diverged():
    torch.manual_seed(0)
    actor, critic = make_agent_modules(SMALL, Specs)
    batch = one_step_batch(actor, torch.Generator().manual_seed(0))
    batch["next", "reward"][3] = float("nan")
    agent = PPOAgent(actor, critic, PPOConfig(minibatch_size=N), seeds=(0,), name="student")
    weights = [p.clone() for p in actor.parameters()]
    with pytest.raises(TrainingDiverged, match="student: PPO loss is nan"):
        agent.update(batch)
    assert all(torch.equal(a, b) for a, b in zip(weights, actor.parameters()))


def test_nan_after_good_minibatches_puts_weights_and_optimiser_back():
    torch.manual_seed(0)
    actor, critic = make_agent_modules(SMALL, Specs)
    gen = torch.Generator().manual_seed(0)
    agent = PPOAgent(actor, critic, PPOConfig(minibatch_size=N // 8, epochs=2), seeds=(0,), name="student")
    agent.update(one_step_batch(actor, gen))  # Adam now has moments to restore
    weights = [p.clone() for p in agent.loss.parameters()]
    moments = [v.clone() for state in agent.optimizer.state.values() for v in state.values()]
    batch = one_step_batch(actor, gen)
    batch["next", "reward"][N - 1] = float("inf")  # minibatch 4 of 8 fails, after four good steps
    with pytest.raises(TrainingDiverged, match=r"student: PPO loss is nan at update 1, epoch 0, minibatch 4 "):
        agent.update(batch)
    assert all(torch.equal(a, b) for a, b in zip(weights, agent.loss.parameters()))
    after = [v for state in agent.optimizer.state.values() for v in state.values()]
    assert len(after) == len(moments) and all(torch.equal(a, b) for a, b in zip(moments, after))


def test_state_dict_round_trip_gives_identical_updates():
    def build():
        torch.manual_seed(0)
        actor, critic = make_agent_modules(SMALL, Specs)
        return PPOAgent(actor, critic, PPOConfig(minibatch_size=16, epochs=2), seeds=(3,))

    batch = one_step_batch(build().actor, torch.Generator().manual_seed(0))
    a = build()
    a.update(batch.clone())
    b = build()
    b.load_state_dict(a.state_dict())
    stats_a = a.update(batch.clone())  # the entropy is a quadrature: no random draws in an update
    assert stats_a == b.update(batch.clone())
    for pa, pb in zip(a.actor.parameters(), b.actor.parameters()):
        assert torch.equal(pa, pb)


def test_compiled_update_matches_the_eager_one():
    def build(compile):
        torch.manual_seed(0)
        actor, critic = make_agent_modules(SMALL, Specs)
        cfg = PPOConfig(minibatch_size=16, epochs=2)
        return PPOAgent(actor, critic, cfg, seeds=(3,), compile=compile)

    batch = one_step_batch(build(None).actor, torch.Generator().manual_seed(0))
    eager, compiled = build(None), build({"backend": "aot_eager"})  # traced by dynamo + AOTAutograd
    for _ in range(2):
        (stats_eager,), (stats_compiled,) = eager.update(batch.clone()), compiled.update(batch.clone())
        assert stats_eager.keys() == stats_compiled.keys()
        assert all(stats_compiled[k] == pytest.approx(v, rel=1e-4, abs=1e-6) for k, v in stats_eager.items())
    for pa, pb in zip(eager.loss.parameters(), compiled.loss.parameters()):
        torch.testing.assert_close(pa, pb, rtol=1e-4, atol=1e-6)


def test_a_bf16_autocast_step_runs_its_products_in_bf16_and_keeps_float32_weights():
    from gcl.models import SeedLinear

    torch.manual_seed(0)
    actor, critic = make_agent_modules(SMALL, Specs)
    agent = PPOAgent(actor, critic, PPOConfig(minibatch_size=16, epochs=1), autocast="bf16")
    batch = one_step_batch(actor, torch.Generator().manual_seed(0))
    before = [p.detach().clone() for p in agent.loss.parameters()]
    dtypes, output_dtypes = [], []
    layers = [m for m in (*actor.modules(), *critic.modules()) if isinstance(m, SeedLinear)]
    hooks = [m.register_forward_hook(lambda m, i, o: (output_dtypes if m.float32_output else dtypes).append(o.dtype))
             for m in layers]
    (stats,) = agent.update(batch)
    for hook in hooks:
        hook.remove()
    # the critic's pass of GAE (outside the step) runs in float32, the step's hidden products in
    # bfloat16; each network's output layer (distribution parameters, value) stays float32
    assert sum(m.float32_output for m in layers) == 2
    assert torch.bfloat16 in dtypes and torch.float32 in dtypes
    assert set(output_dtypes) == {torch.float32}
    assert all(p.dtype == torch.float32 for p in agent.loss.parameters())
    assert any(not torch.equal(a, p) for a, p in zip(before, agent.loss.parameters()))
    assert all(torch.isfinite(torch.tensor(v)) for v in stats.values())
    with pytest.raises(ValueError, match="autocast must be one of bf16"):
        PPOAgent(actor, critic, PPOConfig(), autocast="fp8")


def test_minibatches_carry_only_what_the_loss_reads():
    torch.manual_seed(0)
    actor, critic = make_agent_modules(SMALL, Specs)
    batch = one_step_batch(actor, torch.Generator().manual_seed(0))
    batch["task"] = torch.zeros(N, 1, 30, 30, dtype=torch.bool)  # a per-episode extra, as the curriculum adds
    reference = batch.clone()
    agent = PPOAgent(actor, critic, PPOConfig(minibatch_size=16, epochs=1, entropy_coeff=0.0), seeds=(3,))
    seen = []
    step = agent._minibatch_step
    agent._minibatch_step = lambda minibatch: seen.append((minibatch.shape, set(minibatch.keys(True, True)))) or step(
        minibatch)
    agent.update(batch)
    assert len(seen) == N // 16
    assert seen[0] == (torch.Size([1, 16]),
                       {"lidar", "goal", "velocity", "action", "action_log_prob", "advantage", "value_target"})
    # on those keys the loss equals ClipPPOLoss's on the whole minibatch (advantages given, none re-estimated)
    with torch.no_grad():
        agent.estimate_advantage(reference)
        flat = reference.reshape(1, -1)
        expected = agent.loss(flat)
        got = agent.loss(flat.select(*agent.minibatch_keys))
    for key in ("loss_objective", "loss_critic"):
        torch.testing.assert_close(got[key], expected[key])


def collected_batch(actor, gen, steps: int) -> TensorDict:
    """``[N, steps]`` as the env stack collects it: step ``t + 1``'s observation is step ``t``'s next one,
    except where an episode ended (``done``): there the next observation is the terminal one and the
    following step starts from a restart."""
    obs = [observations(gen) for _ in range(steps + 1)]
    done = torch.rand(N, steps, 1, generator=gen) < 0.2
    out = []
    for t in range(steps):
        td = obs[t].clone()
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            actor(td)
        nxt = torch.where(done[:, t], observations(gen), obs[t + 1])
        nxt["reward"] = torch.randn(N, 1, generator=gen)
        nxt["done"] = done[:, t].clone()
        nxt["terminated"] = done[:, t] & (torch.rand(N, 1, generator=gen) < 0.5)
        td["next"] = nxt
        out.append(td)
    return torch.stack(out, 1)


@pytest.mark.parametrize("seeds", [(0,), (0, 1)])
def test_one_critic_pass_gives_the_values_of_the_next_observations(seeds):
    # two seeds: the truncated steps' next observations are valued by their own seed's critic
    torch.manual_seed(0)
    actor, critic = make_agent_modules(SMALL, Specs, [SeedRNG(s).active for s in seeds] if len(seeds) > 1 else None)
    batch = collected_batch(actor, torch.Generator().manual_seed(0), steps=6)
    agent = PPOAgent(actor, critic, PPOConfig(), seeds=seeds)
    truncated = agent.truncated_steps(batch)
    env, step, valid = truncated
    cut_short = (batch["next", "done"] & ~batch["next", "terminated"])[:, :-1, 0]
    assert cut_short.any() and (batch["next", "terminated"][:, :-1]).any()
    assert sorted(zip(env[valid].tolist(), step[valid].tolist())) == [tuple(i) for i in cut_short.nonzero().tolist()]
    got = agent.estimate_advantage(batch.clone(), truncated)
    # the reference: the critic on every next observation (a second full pass)
    with torch.no_grad():
        value = critic(batch.select(*critic.in_keys))["state_value"]
        next_value = critic(batch["next"].select(*critic.in_keys))["state_value"]
        advantage, target = vec_generalized_advantage_estimate(
            0.99, 0.95, value, next_value, batch["next", "reward"], batch["next", "done"], batch["next", "terminated"],
            time_dim=1)
    torch.testing.assert_close(got["state_value"], value)
    torch.testing.assert_close(got["advantage"], advantage)
    torch.testing.assert_close(got["value_target"], target)


@pytest.mark.parametrize("every_epoch", [True, False])
def test_advantages_are_estimated_before_every_epoch_or_once_per_batch(every_epoch):
    torch.manual_seed(0)
    actor, critic = make_agent_modules(SMALL, Specs)
    batch = collected_batch(actor, torch.Generator().manual_seed(0), steps=6)
    agent = PPOAgent(actor, critic, PPOConfig(minibatch_size=64, epochs=3, advantage_every_epoch=every_epoch), seeds=(0,))
    before = agent.estimate_advantage(batch.clone(), agent.truncated_steps(batch))
    agent.update(batch)  # leaves the last estimate in the batch
    for key in ("advantage", "value_target"):
        # once per batch: the critic of before the update; every epoch: the critic after two epochs' steps
        assert torch.equal(batch[key], before[key]) is not every_epoch


def test_the_minibatch_step_returns_a_tensordict_as_cuda_graph_capture_requires():
    # tensordict's CudaGraphModule (compile.cudagraphs on a GPU) captures only functions that return a
    # tensor collection; the step's per-seed scalars travel as its "scalars" entry [S, k]
    torch.manual_seed(0)
    actor, critic = make_agent_modules(SMALL, Specs)
    agent = PPOAgent(actor, critic, PPOConfig(minibatch_size=16, epochs=1), seeds=(3,))
    batch = agent.estimate_advantage(one_step_batch(actor, torch.Generator().manual_seed(0)))
    out = agent._step(batch.select(*agent.minibatch_keys).reshape(1, -1)[:, :16])
    assert isinstance(out, TensorDict)
    assert out["scalars"].shape == (1, len(agent.scalar_names))
    assert torch.isfinite(out["scalars"]).all()


def test_per_seed_gradient_clip_is_torch_clip_of_each_seed_in_a_constant_number_of_ops():
    """Each seed's slice of stacked gradients is clipped exactly as ``clip_grad_norm_`` clips that seed
    alone, and the clip's operator count grows with the seeds, not with the parameters."""
    from torch.utils._python_dispatch import TorchDispatchMode

    from gcl.ppo import clip_grad_norm_per_seed

    class CountOps(TorchDispatchMode):
        calls = 0

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            self.calls += func.overloadpacket not in (torch.ops.aten.view, torch.ops.aten.select)
            return func(*args, **(kwargs or {}))

    gen = torch.Generator().manual_seed(0)
    shapes = [(16, 5), (16,), (32, 16, 5), (32,), (256, 736), (256,), (4, 256), (4,)]
    for seeds in (1, 3):
        params = [torch.nn.Parameter(torch.zeros(seeds, *shape)) for shape in shapes]
        for i, p in enumerate(params):  # seed 0 is clipped, the last seed (norm < 1) is not
            p.grad = torch.randn(p.shape, generator=gen) * torch.linspace(1e-2, 1e-3, seeds).view(-1, *[1] * len(shapes[i]))
        alone = [[torch.nn.Parameter(p[s].detach().clone()) for p in params] for s in range(seeds)]
        for s, seed_params in enumerate(alone):
            for q, p in zip(seed_params, params):
                q.grad = p.grad[s].clone()
        with CountOps() as count:
            norms = clip_grad_norm_per_seed(params, 1.0, seeds)
        assert count.calls <= 8 + 2 * seeds < 3 * len(params)
        for s, seed_params in enumerate(alone):
            norm = torch.nn.utils.clip_grad_norm_(seed_params, 1.0)
            assert torch.equal(norms[s], norm)
            for q, p in zip(seed_params, params):
                assert torch.equal(q.grad, p.grad[s])
        if seeds == 3:
            assert norms[0] > 1.0 > norms[-1]
