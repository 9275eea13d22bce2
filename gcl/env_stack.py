"""The env stack training steps: a ``BarnNavEnv`` of ``S`` seeds' envs whose tasks their curricula give.

* :class:`SeedLayout`: where each seed's envs sit in the batch (agent-major).
* :class:`CurriculumEnv`: one env call plus each seed's curriculum bookkeeping per step, the
  curricula's updates at an iteration boundary; what ``gcl train`` collects from and ``gcl bench
  env`` times (:func:`gcl.bench.training_stack`).
* :class:`SplitPolicy`, :func:`collection_policy`: the student's and the antagonist's policies as
  collection calls them.
* :func:`episode_stats`: per-seed means of the episodes that ended in a collected batch.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl import compile_with_warmup
from torchrl.envs.utils import ExplorationType, set_exploration_type

from gcl.config import CompileConfig
from gcl.models import SeededSampler
from gcl.seeding import SeedRNG


class SeedLayout:
    """Where each seed's envs sit in a batch of ``S`` seeds x ``A`` agents x ``M`` slots (agent-major).

    Env ``a * S * M + s * M + i`` is agent ``a`` of seed ``s`` on slot ``i``; within one seed's
    curriculum the same env is ``a * M + i`` (:class:`~gcl.curriculum.CurriculumTransform`'s layout).

    Attributes:
        rows: ``[S, A * M]`` int64, seed ``s``'s envs in its own order.
    """

    def __init__(self, num_seeds: int, agents: int, num_slots: int):
        self.num_seeds, self.agents, self.num_slots = num_seeds, agents, num_slots
        self.num_envs = num_seeds * agents * num_slots
        self.rows = torch.arange(self.num_envs).reshape(agents, num_seeds, num_slots).transpose(0, 1).reshape(num_seeds, -1)
        self._device_rows: dict[torch.device, torch.Tensor] = {}

    @property
    def trivial(self) -> bool:
        """One seed: the batch is that seed's envs in its own order."""
        return self.num_seeds == 1

    def rows_on(self, device) -> torch.Tensor:
        device = torch.device(device)
        if device not in self._device_rows:
            self._device_rows[device] = self.rows.to(device)
        return self._device_rows[device]

    def split(self, x: torch.Tensor) -> torch.Tensor:
        """``[N, *F]`` -> ``[S, A * M, *F]``: each seed's envs in its own order."""
        return x[self.rows_on(x.device)]

    def join(self, parts: torch.Tensor) -> torch.Tensor:
        """``[S, A * M, *F]`` -> ``[N, *F]`` (the inverse of :meth:`split`)."""
        out = parts.new_empty((self.num_envs, *parts.shape[2:]))
        out[self.rows_on(parts.device).reshape(-1)] = parts.reshape(self.num_envs, *parts.shape[2:])
        return out

    def take(self, tree: Any, seed_index: int) -> Any:
        """Seed ``seed_index``'s rows of every ``[N, ...]`` tensor in a nested dict (others kept)."""
        if isinstance(tree, dict):
            return {k: self.take(v, seed_index) for k, v in tree.items()}
        if isinstance(tree, torch.Tensor) and tree.ndim and tree.shape[0] == self.num_envs:
            return tree[self.rows_on(tree.device)[seed_index]].clone()
        return tree

    def put(self, trees: Sequence[Any]) -> Any:
        """One nested dict of ``[N, ...]`` tensors from every seed's :meth:`take` (the first seed's other entries)."""
        first = trees[0]
        if isinstance(first, dict):
            return {k: self.put([t[k] for t in trees]) for k in first}
        per_seed = self.agents * self.num_slots
        if isinstance(first, torch.Tensor) and first.ndim and first.shape[0] == per_seed:
            return self.join(torch.stack(list(trees)))
        return first


# ------------------------------------------------------------------ env stack
class SplitPolicy(TensorDictModuleBase):
    """Student policy on envs ``[0, K)``, antagonist policy on ``[K, 2K)`` of a ``[2K]`` batch."""

    def __init__(self, student, antagonist, num_student_envs: int):
        super().__init__()
        self.student, self.antagonist, self.num_student_envs = student, antagonist, num_student_envs
        self.in_keys = list(student.in_keys)
        self.out_keys = list(student.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.num_student_envs
        first = self.student(tensordict[:k].clone(False))
        second = self.antagonist(tensordict[k:].clone(False))
        out = torch.cat([first, second], 0)
        tensordict.update(out.select(*self.out_keys, strict=False))
        return tensordict


def collection_policy(actor, generators: Sequence[torch.Generator], compiling: CompileConfig, device: torch.device):
    """An actor as collection calls it, sampled with each seed's own generator (:class:`~gcl.models.SeededSampler`):
    its network compiled (``compile.policy``, TorchRL's ``compile_with_warmup``) or, with ``compile.cudagraphs`` on a
    CUDA device, the network and the sampling from the drawn noise replayed as one CUDA graph."""
    net = actor.module[0]  # the TensorDictModule writing loc and scale
    if compiling.policy:
        net = compile_with_warmup(net, warmup=1, **compiling.torch_compile_kwargs())
    return SeededSampler(actor, generators, params=net, cuda_graph=compiling.cudagraphs and device.type == "cuda")


#: the keys of :func:`episode_stats` after ``episodes``, and the ``"next"`` entries they average
EPISODE_STATS = {"return": "episode_reward", "success": "success", "collision": "collision", "progress": "progress",
                 "steps": "step_count"}


def episode_stats(batch: TensorDictBase, num_seeds: int = 1) -> list[dict[str, float]]:
    """Per seed, means over the episodes that finished inside a seed-major batch ``[S * N, T]`` (NaN if none);
    one host read."""
    nxt = batch["next"]
    done = nxt["done"].reshape(num_seeds, -1)
    sums = [torch.where(done, nxt[key].reshape(num_seeds, -1).double(), 0.0).sum(1) for key in EPISODE_STATS.values()]
    table = torch.stack([done.sum(1).double(), *sums], 1).tolist()
    return [{"episodes": count, **{k: (v / count if count else math.nan) for k, v in zip(EPISODE_STATS, rest)}}
            for count, *rest in table]


class CurriculumEnv:
    """The env stack that training and ``gcl bench env`` step: a ``BarnNavEnv`` whose tasks curricula give.

    One curriculum per seed (:class:`SeedLayout`: seed ``s``'s envs are ``layout.rows[s]``). Per step,
    :meth:`step_and_maybe_reset`: one ``BarnNavEnv.step_and_maybe_reset`` (one backend call: the
    step and the restarts of the envs it ended, each on the pool row of its input's
    ``task_index``), then each curriculum transform's bookkeeping on its seed's envs
    (:meth:`CurriculumTransform.record`) and the rows they restart on at the next step
    (:meth:`CurriculumTransform.restart_index`), written as the returned tensordict's
    ``task_index``. All of it tensor ops on the env's device: nothing is read on the host but the
    env's action check.

    At an iteration boundary, :meth:`end_iteration`: each curriculum's update
    (:meth:`Curriculum.update`, inside its seed's :class:`SeedRNG`), then one TorchRL reset
    (``env.reset`` with ``_reset`` and the curricula's ``task`` / ``task_index``) of the envs whose
    slot got a new task. The curricula's real tasks must be the env's task pool, row for row (the
    trainer builds both from the training split).

    Args:
        env: the ``BarnNavEnv`` (``num_envs`` = the curricula's envs together).
        curricula: a :class:`~gcl.curriculum.Curriculum`, or one per seed (all with the same slots and agents).
        rngs: the seeds' :class:`SeedRNG` (``None``: the global RNG, for a single curriculum).
        cuda_graphs: replay each curriculum's per-step bookkeeping as one CUDA graph on a CUDA device
            (:meth:`CurriculumTransform.use_cuda_graph <gcl.curriculum.CurriculumTransform.use_cuda_graph>`).

    Attributes:
        td: the carried tensordict (the next step's input), after :meth:`reset`.
        layout: the :class:`SeedLayout`.
    """

    def __init__(self, env, curricula, rngs: Sequence[SeedRNG] | None = None, cuda_graphs: bool = False):
        self.curricula = list(curricula) if isinstance(curricula, (list, tuple)) else [curricula]
        first = self.curricula[0]
        agents = 2 if first.uses_antagonist else 1
        self.layout = SeedLayout(len(self.curricula), agents, first.num_envs // agents)
        if env.num_envs != self.layout.num_envs:
            raise ValueError(f"the env has {env.num_envs} envs, the curriculum {self.layout.num_envs}")
        if any(c.num_envs != first.num_envs for c in self.curricula):
            raise ValueError("the curricula of one env stack must have the same number of envs")
        self.env = env
        self.transforms = [c.transform for c in self.curricula]
        for transform in self.transforms:
            transform.set_device(env.device)
            transform.use_cuda_graph(cuda_graphs)
        self.rngs = list(rngs) if rngs is not None else None
        self.td: TensorDictBase | None = None

    @property
    def num_envs(self) -> int:
        return self.env.num_envs

    def _seed_context(self, index: int):
        return self.rngs[index].active() if self.rngs is not None else contextlib.nullcontext()

    def _restart_index(self) -> torch.Tensor:
        if self.layout.trivial:
            return self.transforms[0].restart_index()
        return self.layout.join(torch.stack([t.restart_index() for t in self.transforms]))

    def reset(self, envs: torch.Tensor | None = None) -> TensorDictBase:
        """Start the episodes of every env (or those where ``envs [N]`` bool) on the curricula's tasks.

        Sets and returns :attr:`td`. A TorchRL reset (a few host reads), once per iteration at most.
        """
        n, dev = self.env.num_envs, self.env.device
        mask = torch.ones(n, dtype=torch.bool, device=dev) if envs is None else envs.to(dev)
        masks = mask[None] if self.layout.trivial else self.layout.split(mask)
        parts = []
        for s, transform in enumerate(self.transforms):
            with self._seed_context(s):
                parts.append(transform.reset_entries(TensorDict({"_reset": masks[s].unsqueeze(-1)},
                                                                batch_size=masks[s].shape, device=dev)))
        entries = parts[0] if self.layout.trivial else TensorDict(
            {key: self.layout.join(torch.stack([p[key] for p in parts])) for key in parts[0].keys()},
            batch_size=[n], device=dev)
        if self.td is None or envs is None:
            td = self.env.reset(entries)
        else:
            td = self.env.reset(self.td.update(entries))
        td = td.exclude("task", "_reset")
        self.td = td.set("task_index", self._restart_index())
        return self.td

    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """TorchRL's ``step_and_maybe_reset`` of the stack: ``(tensordict with "next", next step's input)``."""
        tensordict, carried = self.env.step_and_maybe_reset(tensordict)
        nxt = tensordict.get("next")
        if self.layout.trivial:
            self.transforms[0].record(tensordict, nxt)
        else:
            t0 = self.transforms[0]
            split = self.layout.split
            reward, done = split(nxt.get(t0.reward_key)), split(nxt.get(t0.done_key))
            index = tensordict.get(t0.index_key, None) if t0.index_key is not None else None
            index = None if index is None else split(index)
            returns, k = [], reward.shape[1]
            for s, transform in enumerate(self.transforms):
                step = TensorDict({} if index is None else {transform.index_key: index[s]}, batch_size=[k])
                out = transform.record(step, TensorDict({transform.reward_key: reward[s], transform.done_key: done[s]},
                                                        batch_size=[k]))
                returns.append(out.get(transform.return_key))
            nxt.set(t0.return_key, self.layout.join(torch.stack(returns)))
        return tensordict, carried.set("task_index", self._restart_index())

    @torch.no_grad()
    def collect(self, policy, steps: int) -> TensorDictBase:
        """``steps`` steps of ``policy`` (sampled actions) from :attr:`td`: the batch ``[N, steps]``."""
        td, out = self.td, []
        with set_exploration_type(ExplorationType.RANDOM):
            for _ in range(steps):
                acted = policy(td)
                if acted is not td:
                    td.update(acted)
                step, td = self.step_and_maybe_reset(td)
                out.append(step)
        self.td = td
        return torch.stack(out, dim=1)

    def end_iteration(self) -> list[dict[str, float]]:
        """Each curriculum's update at an iteration boundary (its scalars, per seed), and the restart of the
        envs given new tasks."""
        logs, masks = [], []
        for s, curriculum in enumerate(self.curricula):
            with self._seed_context(s):
                scalars, restart = curriculum.update()
            logs.append(scalars)
            masks.append(restart)
        if any(m is not None for m in masks):
            per_seed = self.layout.agents * self.layout.num_slots
            masks = [torch.zeros(per_seed, dtype=torch.bool, device=self.env.device) if m is None else m.to(self.env.device)
                     for m in masks]
            self.reset(masks[0] if self.layout.trivial else self.layout.join(torch.stack(masks)))
        return logs

    def state_dict(self, seed_index: int = 0) -> dict[str, Any]:
        """Seed ``seed_index``'s simulator rows, carried tensordict rows and curriculum (CPU copies),
        in the layout of a one-seed stack."""
        sim, td = self.env.get_sim_state(), self.td.cpu().to_dict()
        if not self.layout.trivial:
            sim, td = self.layout.take(sim, seed_index), self.layout.take(td, seed_index)
        return {"sim": sim, "td": td, "curriculum": self.curricula[seed_index].state_dict()}

    def load_state_dict(self, states: dict[str, Any] | Sequence[dict[str, Any]]) -> None:
        """Restore :meth:`state_dict` of every seed (a list, in seed order; one dict for one seed)."""
        states = [states] if isinstance(states, dict) else list(states)
        if len(states) != len(self.curricula):
            raise ValueError(f"{len(states)} seed states for an env stack of {len(self.curricula)} seeds")
        for curriculum, state in zip(self.curricula, states):
            curriculum.load_state_dict(state["curriculum"])
        if self.layout.trivial:
            sim, td = states[0]["sim"], states[0]["td"]
        else:
            sim, td = self.layout.put([s["sim"] for s in states]), self.layout.put([s["td"] for s in states])
        self.env.set_sim_state(sim)
        self.td = TensorDict(td, batch_size=self.env.batch_size).to(self.env.device)
