"""The student's PPO update alone, timed for 1 and more seeds stacked, without a simulator.

    python benchmarks/ppo_update.py [--seeds 1 5] [--envs 2048] [--steps 32] [--minibatch 4096]
                                    [--epochs 5] [--reps 3] [--device cpu|cuda] [--cudagraphs]
                                    [--conv-impl grouped|windows|banded] [--conv-tile T|0]
                                    [--autocast bf16] [--tf32] [--advantage-once]
                                    [--cudnn-benchmark] [--compile [MODE]] [--profile K] [--json]

``gcl bench train`` times whole iterations (collection, update, curriculum) of a config. This script
isolates the update: for each ``S`` of ``--seeds`` it builds the default networks
(:func:`gcl.models.make_agent_modules`, ``S`` seeds stacked) and a :class:`gcl.ppo.PPOAgent` with
the given minibatch size and epochs, fills a batch of ``S * envs`` envs x ``steps`` steps with
random observations in the BARN env's layout (720-beam lidar in metres, goal, velocity) and
actions from the actor, and times ``--reps`` calls of ``PPOAgent.update`` after one untimed call
(the CUDA-graph capture, with ``--cudagraphs``, happens there). The defaults are the ``fast``
preset's batch (2048 envs x 32 steps per seed, minibatches of 4096, 5 epochs: 80 gradient steps).

Backend switches that can be timed: ``--conv-impl`` (``model.conv_impl``: how the seed-stacked
convs run; ``--conv-tile``: ``model.conv_tile`` of ``banded``, 0 for the whole signal),
``--autocast bf16`` runs the minibatch step's loss (and so its backward) under ``torch.autocast`` in
bfloat16 (``PPOAgent(autocast="bf16")``, ``compile.autocast`` of ``gcl train``; a change of the
arithmetic), ``--tf32`` lets float32 matmuls use TF32 tensor cores
(``torch.backends.cuda.matmul.allow_tf32``, set before any network is built; also a change of the
arithmetic), ``--cudnn-benchmark`` turns on cuDNN's autotuner. ``--advantage-once`` estimates the
advantages once per batch instead of before every epoch (``ppo.advantage_every_epoch=false``; a change
of the algorithm, not of the arithmetic). ``--compile`` hands the minibatch step to ``torch.compile``
(inductor; ``compile.update=true`` of ``gcl train``, optionally with a ``compile.mode``), the first
step eager (TorchRL's ``compile_with_warmup``); the untimed first update then includes the compile.

``--profile K`` then runs one more update of each ``S`` under :mod:`torch.profiler` and prints its
kernels (CUDA; on the CPU its operators): how many calls, their total time, and the ``K`` that took
the most, each with its calls and time. It answers what bounds a step: a few long kernels (the
arithmetic) or many short ones (their count).

Columns: seconds per update, milliseconds per gradient step, and the update's rate in transitions
per second (``S * envs * steps / seconds``); ``x S=first`` is a row's rate over the first row's.
This folder is not part of the installed package; ``gcl`` must be importable (``pip install -e .``).
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded

from barn_nav.sim.config import SimConfig
from gcl.config import CompileConfig
from gcl.models import CONV_IMPLS, ModelConfig, make_agent_modules
from gcl.ppo import AUTOCAST_DTYPES, PPOAgent, PPOConfig

SIM = SimConfig()  # the env's defaults: beams, lidar range (m), action bounds (m/s, rad/s)
NUM_BEAMS, MAX_RANGE = SIM.num_beams, SIM.max_range
LOW, HIGH = torch.tensor([SIM.v_min, -SIM.w_max]), torch.tensor([SIM.v_max, SIM.w_max])


class BarnSpecs:
    """The BARN env's spec layout for ``n`` envs, without a simulator."""

    def __init__(self, n: int, device: torch.device):
        def real(*shape):  # every leaf on the Composite's device (CUDA refuses a CPU leaf there)
            return Unbounded(shape=(n, *shape), device=device)

        self.action_spec = Bounded(LOW.expand(n, 2), HIGH.expand(n, 2), shape=(n, 2), device=device)
        self.observation_spec = Composite(lidar=real(NUM_BEAMS), goal=real(2), velocity=real(2), shape=(n,),
                                          device=device)


def random_batch(actor, n: int, steps: int, device: torch.device, gen: torch.Generator) -> TensorDict:
    """A collected batch ``[n, steps]`` of random observations, the actor's actions and random rewards,
    laid out as the env stack collects it: step ``t``'s next observation is step ``t + 1``'s, except
    where an episode ended (1% of steps), whose next observation is a terminal one of its own."""

    def observations(length):
        return TensorDict({"lidar": torch.rand(n, length, NUM_BEAMS, generator=gen, device=device) * MAX_RANGE,
                           "goal": torch.randn(n, length, 2, generator=gen, device=device),
                           "velocity": torch.randn(n, length, 2, generator=gen, device=device)}, [n, length])

    following = observations(steps + 1)
    batch = following[:, :-1].clone()
    with torch.no_grad():
        actor(batch)
    done = torch.rand(n, steps, 1, generator=gen, device=device) < 0.01
    nxt = torch.where(done, observations(steps), following[:, 1:])
    nxt.update({"reward": torch.randn(n, steps, 1, generator=gen, device=device), "done": done,
                "terminated": done.clone()})
    batch["next"] = nxt
    return batch


def time_update(seeds: int, args, device: torch.device) -> dict:
    n = seeds * args.envs
    torch.manual_seed(0)
    initialisers = [torch.random.fork_rng] * seeds if seeds > 1 else None
    model = ModelConfig(conv_impl=args.conv_impl, conv_tile=args.conv_tile or None)
    actor, critic = make_agent_modules(model, BarnSpecs(n, device), initialisers)
    actor, critic = actor.to(device), critic.to(device)
    ppo = PPOConfig(minibatch_size=args.minibatch, epochs=args.epochs, advantage_every_epoch=not args.advantage_once)
    agent = PPOAgent(actor, critic, ppo,
                     seeds=tuple(range(seeds)), cudagraphs=args.cudagraphs,
                     compile=None if args.compile is None else CompileConfig(mode=args.compile or None).torch_compile_kwargs(),
                     autocast=None if args.autocast == "none" else args.autocast)
    gen = torch.Generator(device=device).manual_seed(0)
    batch = random_batch(actor, n, args.steps, device, gen)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    t0 = time.perf_counter()
    agent.update(batch)  # compiles / captures
    sync()
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(args.reps):
        agent.update(batch)
    sync()
    seconds = (time.perf_counter() - t0) / args.reps
    per_seed = args.envs * args.steps
    steps = args.epochs * max(1, per_seed // min(args.minibatch, per_seed))
    row = {"seeds": seeds, "update_s": seconds, "step_ms": seconds / steps * 1e3, "gradient_steps": steps,
           "transitions_per_s": n * args.steps / seconds, "first_update_s": first_s}
    if args.profile:
        row["profile"] = profile_update(agent, batch, device, args.profile)
    return row


def profile_update(agent: PPOAgent, batch: TensorDict, device: torch.device, top: int) -> dict:
    """One more ``agent.update(batch)`` under :mod:`torch.profiler`: its kernels on a GPU (operators on the
    CPU), as ``{"calls", "total_ms", "wall_ms", "top": [{"name", "calls", "total_ms"}, ...]}``."""
    from torch.profiler import ProfilerActivity, profile

    cuda = device.type == "cuda"
    activities = [ProfilerActivity.CPU, ProfilerActivity.CUDA] if cuda else [ProfilerActivity.CPU]
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    with profile(activities=activities) as prof:
        t0 = time.perf_counter()
        agent.update(batch)
        sync()
        wall = time.perf_counter() - t0
    kind = torch.autograd.DeviceType.CUDA if cuda else torch.autograd.DeviceType.CPU
    totals: dict[str, list[float]] = defaultdict(lambda: [0, 0.0])  # name -> [calls, microseconds]
    for event in prof.events():
        if event.device_type == kind and (cuda or event.cpu_parent is None):  # CPU: top-level operators only
            entry = totals[event.name]
            entry[0] += 1
            entry[1] += event.time_range.elapsed_us()
    ranked = sorted(totals.items(), key=lambda item: -item[1][1])
    return {"calls": int(sum(c for c, _ in totals.values())), "total_ms": sum(t for _, t in totals.values()) / 1e3,
            "wall_ms": wall * 1e3,
            "top": [{"name": name, "calls": int(c), "total_ms": t / 1e3} for name, (c, t) in ranked[:top]]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 5])
    parser.add_argument("--envs", type=int, default=2048, help="envs per seed")
    parser.add_argument("--steps", type=int, default=32, help="steps per env in the batch")
    parser.add_argument("--minibatch", type=int, default=4096, help="minibatch size per seed")
    parser.add_argument("--epochs", type=int, default=5)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--cudagraphs", action="store_true", help="the minibatch step as a CUDA graph (GPU only)")
    parser.add_argument("--conv-impl", choices=CONV_IMPLS, default=ModelConfig.conv_impl,
                        help="model.conv_impl: grouped conv1d, batched matmuls of the windows, or of banded matrices")
    parser.add_argument("--conv-tile", type=int, default=ModelConfig.conv_tile,
                        help="model.conv_tile: output positions per tile of banded (0: the whole signal)")
    parser.add_argument("--autocast", choices=["none", *AUTOCAST_DTYPES], default="none",
                        help="the minibatch step under torch.autocast in this dtype (compile.autocast)")
    parser.add_argument("--tf32", action="store_true", help="torch.backends.cuda.matmul.allow_tf32 = True")
    parser.add_argument("--cudnn-benchmark", action="store_true", help="torch.backends.cudnn.benchmark = True")
    parser.add_argument("--advantage-once", action="store_true",
                        help="advantages once per batch, not before every epoch (ppo.advantage_every_epoch=false)")
    parser.add_argument("--compile", nargs="?", const="", default=None, metavar="MODE",
                        help="torch.compile the minibatch step (inductor), optionally with this mode")
    parser.add_argument("--profile", type=int, default=0, metavar="K",
                        help="one more update of each S under torch.profiler: its kernel count and top K kernels")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    torch.backends.cudnn.benchmark = args.cudnn_benchmark
    torch.backends.cuda.matmul.allow_tf32 = args.tf32
    rows = [time_update(s, args, device) for s in args.seeds]
    if args.json:
        print(json.dumps({"device": str(device), "cudagraphs": args.cudagraphs, "conv_impl": args.conv_impl,
                          "conv_tile": args.conv_tile,
                          "autocast": args.autocast, "tf32": args.tf32, "cudnn_benchmark": args.cudnn_benchmark,
                          "advantage_once": args.advantage_once, "compile": args.compile,
                          "rows": rows}, indent=1))
        return 0
    print(f"device {device}, {args.envs} envs x {args.steps} steps per seed, minibatch {args.minibatch}, "
          f"{args.epochs} epochs, cudagraphs {args.cudagraphs}, conv_impl {args.conv_impl} (tile {args.conv_tile}), "
          f"autocast {args.autocast}, tf32 {args.tf32}, cudnn_benchmark {args.cudnn_benchmark}, "
          f"advantage once {args.advantage_once}")
    print(f"{'S':>3} {'update s':>9} {'ms/step':>8} {'transitions/s':>14} {'x S=' + str(rows[0]['seeds']):>7}")
    for row in rows:
        print(f"{row['seeds']:>3} {row['update_s']:>9.3f} {row['step_ms']:>8.2f} {row['transitions_per_s']:>14,.0f} "
              f"{row['transitions_per_s'] / rows[0]['transitions_per_s']:>7.2f}")
    for row in rows:
        if "profile" in row:
            prof = row["profile"]
            what = "kernels" if device.type == "cuda" else "top-level operators"
            print(f"\nS={row['seeds']}, one update profiled ({prof['wall_ms']:.1f} ms wall): {prof['calls']:,} {what}, "
                  f"{prof['total_ms']:.1f} ms in all")
            for entry in prof["top"]:
                print(f"  {entry['total_ms']:9.2f} ms {entry['calls']:7,}x  {entry['name'][:100]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
