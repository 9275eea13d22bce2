"""The collection's CUDA graphs compute what their functions compute: GraphedFunction on its own, and a whole
collection (the policy with its sampling, each curriculum's bookkeeping) graphed against the same collection eager.
The CUDA cases run where there is a CUDA device (skipped on the CPU machine); the CPU cases check the eager path
the graphs replay."""

from __future__ import annotations

import pytest
import torch

from gcl.config import compose
from gcl.cuda_graphs import GraphedFunction
from gcl.curriculum.transform import DEVICE_DRAW_TABLES, STEP_TABLES, record_step
from gcl.trainer import Trainer

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def _bookkeeping(x: torch.Tensor, y: torch.Tensor, scale: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Some small kernels: what a graph of the collection's per-step work looks like."""
    z = torch.where(y > 0, x * scale, -x).cumsum(0)
    return z, (z.sum() + y.float().mean()).reshape(1)


def test_a_graphed_function_on_the_cpu_is_the_function():
    scale = torch.tensor(2.0)
    fn = GraphedFunction(lambda x, y: _bookkeeping(x, y, scale), warmup=0)
    x, y = torch.randn(7), torch.randint(-3, 3, (7,))
    for got, want in zip(fn(x, y), _bookkeeping(x, y, scale)):
        assert torch.equal(got, want)
    assert not fn.captured


@needs_cuda
def test_a_graphed_function_replays_what_the_function_computes():
    torch.manual_seed(0)
    scale = torch.tensor(2.0, device="cuda")
    fn = GraphedFunction(lambda x, y: _bookkeeping(x, y, scale), warmup=2, constants=(scale,))
    outputs = []
    for call in range(6):
        if call == 4:
            scale.fill_(-0.5)  # a constant is read where it is, at each replay
        x, y = torch.randn(4096, device="cuda"), torch.randint(-3, 3, (4096,), device="cuda")
        got = fn(x, y)
        outputs.append(got)
        for g, want in zip(got, _bookkeeping(x, y, scale)):
            assert torch.equal(g, want)
        assert fn.captured == (call >= 2)
    assert all(a is b for a, b in zip(outputs[2], outputs[5]))  # a replay writes the graph's own buffers


def _tables(m: int, agents: int, device_draws: bool, generator: torch.Generator):
    n = m * agents
    tables = [torch.randn(n, generator=generator), torch.randint(0, 3, (n,), generator=generator),
              torch.randint(0, 3, (m,), generator=generator), torch.rand(m, generator=generator) < 0.2,
              torch.randint(0, 2, (m, agents), generator=generator), torch.randn(m, agents, generator=generator),
              torch.randn(m, agents, generator=generator), torch.zeros(7, dtype=torch.float64)]
    if device_draws:
        tables += [torch.randint(0, 5, (n,), generator=generator), torch.rand(m, 3, 3, generator=generator) < 0.5,
                   torch.randint(0, 5, (m,), generator=generator), torch.rand(m, generator=generator) < 0.5,
                   torch.rand(m, generator=generator) < 0.5]
    return tables


@pytest.mark.parametrize("agents, device_draws", [(1, True), (2, False)])
def test_a_step_of_bookkeeping_is_a_pure_function(agents, device_draws):
    """``record_step`` leaves its inputs as they were (a graph replays it on copies of them) and gives the same
    outputs for the same inputs."""
    g = torch.Generator().manual_seed(3)
    m = 16
    tasks = torch.rand(5, 3, 3, generator=g) < 0.5 if device_draws else None
    measures = torch.rand(5, 2, generator=g, dtype=torch.float64) if device_draws else None
    reward, done = torch.randn(m * agents, 1, generator=g), torch.rand(m * agents, 1, generator=g) < 0.4
    tables = _tables(m, agents, device_draws, g)
    before = [t.clone() for t in tables]
    first = record_step(agents, 1, tasks, measures, reward, done, *tables)
    second = record_step(agents, 1, tasks, measures, reward, done, *tables)
    assert all(torch.equal(a, b) for a, b in zip(tables, before))
    assert len(first) == 1 + len(STEP_TABLES) + (len(DEVICE_DRAW_TABLES) if device_draws else 0)
    assert all(torch.equal(a, b) for a, b in zip(first, second))
    ret, episode_return = first[0], first[1]
    torch.testing.assert_close(ret.squeeze(-1), tables[0] + reward.squeeze(-1))
    assert torch.equal(episode_return, torch.where(done.squeeze(-1), 0.0, ret.squeeze(-1)))


def _collections(overrides: list[str], tmp_path, graphs: bool, iterations: int = 3):
    trainer = Trainer(compose(["preset=fast", "env.num_envs=64", "trainer.frames_per_env=8", "trainer.eval_interval=0",
                               "trainer.checkpoint_interval=0", "trainer.progress_bar=false", "logger=csv",
                               f"run_dir={tmp_path / ('graphed' if graphs else 'eager')}", *overrides]))
    try:
        policies = [trainer.policy.student, trainer.policy.antagonist] if hasattr(trainer.policy, "student") \
            else [trainer.policy]
        for policy in policies:
            policy._act.enabled = graphs
        for transform in trainer.env.transforms:
            transform.use_cuda_graph(graphs)
        out = []
        for _ in range(iterations):
            out.append(trainer.env.collect(trainer.policy, trainer.cfg.trainer.frames_per_env).cpu())
            out.append(trainer.env.end_iteration())
        captured = [p._act.captured for p in policies] + [t._step_fn.captured for t in trainer.env.transforms]
        return out, captured
    finally:
        trainer.close()


@needs_cuda
@pytest.mark.parametrize("method, seeds", [("base_rl", "[0,1]"), ("gcl", "[0]")])
def test_a_graphed_collection_is_the_eager_collection(tmp_path, method, seeds):
    """The ``fast`` preset's collection with its graphs (policy and sampling, the curricula's bookkeeping) gives the
    batches and the curricula's logs of the same collection eager, bit for bit."""
    overrides = [f"method={method}", f"seeds={seeds}"]
    graphed, captured = _collections(overrides, tmp_path, graphs=True)
    eager, _ = _collections(overrides, tmp_path, graphs=False)
    assert all(captured)
    for got, want in zip(graphed, eager):
        if isinstance(got, list):
            assert got == want
            continue
        assert set(got.keys(True, True)) == set(want.keys(True, True))
        for key in want.keys(True, True):
            assert torch.equal(got[key], want[key]), key
