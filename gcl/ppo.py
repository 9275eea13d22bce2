"""PPO learner: TorchRL's ClipPPOLoss + GAE + Adam over shuffled minibatch epochs, for S seeds at once.

:class:`PPOAgent` owns an actor/critic pair and updates it from one collected
batch at a time, in the manner of TorchRL's ``sota-implementations/ppo``:
per epoch, advantages are recomputed with the current critic (one pass over the
batch values both the observations and, shifted a step, the next observations; with
``advantage_every_epoch=False`` once per batch, as CleanRL does), the keys the
loss reads are flattened and shuffled in one gather, the shuffled batch is cut
into contiguous minibatches, and each minibatch takes one clipped-gradient Adam
step on ``loss_objective + loss_critic + loss_entropy``.

Seeds. The networks may hold ``S`` seeds' weights stacked (:mod:`gcl.models`); the agent then
trains ``S`` independent learners in one pass. A collected batch is seed-major (``[S * N, T]``),
each seed's transitions are shuffled by its own generator, and a minibatch is ``[S, B]``: ``B``
transitions of every seed. The loss is the sum over seeds of each seed's mean loss (so each
seed's gradient is its own loss's), advantages are standardised per seed, the gradient is
clipped per seed, and Adam is elementwise with one learning rate for all: seed ``s`` takes the
steps it would take alone. A non-finite step of any seed puts every seed back to the start of
the update and raises, naming the seeds.

The minibatch step (loss, backward, clip, Adam) is one function, which ``compile`` hands to
``torch.compile`` and ``cudagraphs`` replays as a CUDA graph (tensordict's ``CudaGraphModule``,
with a capturable Adam), as the sota-implementations do.

The same class trains the student, the antagonist and (with its own config, one seed)
the GCL teacher.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import CudaGraphModule
from torchrl import compile_with_warmup
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value.functional import generalized_advantage_estimate

from barn_nav.sim.config import check_fields, setting
from gcl.transfer import to_device

#: loss terms summed into the optimised loss (ClipPPOLoss output keys)
LOSS_KEYS: tuple[str, ...] = ("loss_objective", "loss_critic", "loss_entropy")
#: other ClipPPOLoss outputs averaged into the training scalars
EXTRA_KEYS: tuple[str, ...] = ("entropy", "clip_fraction", "kl_approx")
#: ``autocast`` names of :class:`PPOAgent` (``compile.autocast``) and their dtypes
AUTOCAST_DTYPES: dict[str, torch.dtype] = {"bf16": torch.bfloat16}


class TrainingDiverged(RuntimeError):
    """A PPO loss or gradient became non-finite; the parameters were not updated with it."""


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters (defaults: the paper's student; teacher uses lr 1e-4, epochs 10).

    Attributes:
        lr: Adam learning rate.
        epochs: passes over each collected batch.
        minibatch_size: transitions per gradient step (the batch is flattened over env x time;
            a batch smaller than this is one minibatch).
        gamma: discount factor.
        gae_lambda: GAE lambda.
        clip_epsilon: PPO ratio clip.
        entropy_coeff: weight of the entropy bonus.
        critic_coeff: weight of the value loss.
        loss_critic_type: ``"l2"``, ``"l1"`` or ``"smooth_l1"``.
        normalize_advantage: standardise advantages within each minibatch.
        advantage_every_epoch: estimate the advantages again with the current critic before every
            epoch (TorchRL's ``sota-implementations/ppo``); ``False``: once per batch, before the first
            epoch (CleanRL's and Stable-Baselines3's PPO), which saves ``epochs - 1`` critic passes
            over the batch.
        max_grad_norm: global gradient-norm clip.
        anneal_lr: decay the learning rate linearly to 0 over training (``set_progress``).
    """

    lr: float = setting(3e-4, gt=0)
    epochs: int = setting(5, ge=1)
    minibatch_size: int = setting(1024, ge=1)
    gamma: float = setting(0.99, gt=0, le=1)
    gae_lambda: float = setting(0.95, ge=0, le=1)
    clip_epsilon: float = setting(0.2, gt=0)
    entropy_coeff: float = setting(1e-3, ge=0)
    critic_coeff: float = setting(0.5, ge=0)
    loss_critic_type: str = setting("l2", choices=("l2", "l1", "smooth_l1"))
    normalize_advantage: bool = True
    advantage_every_epoch: bool = True
    max_grad_norm: float = setting(1.0, gt=0)
    anneal_lr: bool = False

    def __post_init__(self):
        check_fields(self)


class SeedwiseClipPPOLoss(ClipPPOLoss):
    """TorchRL's ``ClipPPOLoss`` that also keeps, for the last call, each sample's log importance weight,
    approximate KL and policy entropy, so that the agent can average them per seed (the loss's own
    ``clip_fraction`` and ``kl_approx`` are means over the whole minibatch).

    The entropy kept is the current distribution's ``entropy()`` with its gradient: the agent adds the
    entropy bonus from it (the loss is built with ``entropy_bonus=False``), because ClipPPOLoss's own
    entropy path reads the entropy's finiteness on the host, which a CUDA graph cannot capture.
    """

    def _log_weight(self, tensordict, adv_shape):
        log_weight, dist, kl_approx, log_is_weight = super()._log_weight(tensordict, adv_shape)
        self.sample_log_weight, self.sample_kl = log_weight.detach(), kl_approx.detach()
        self.sample_entropy = dist.entropy()
        return log_weight, dist, kl_approx, log_is_weight


def clip_grad_norm_per_seed(params: Sequence[torch.Tensor], max_norm: float, num_seeds: int) -> torch.Tensor:
    """``torch.nn.utils.clip_grad_norm_`` for each seed of seed-stacked ``params`` (leading dim ``S``).

    Seed ``s``'s gradients (``p.grad[s]`` for every ``p``) are scaled by
    ``min(1, max_norm / (norm_s + 1e-6))``, where ``norm_s`` is the 2-norm of the per-parameter norms
    (as torch's clip). Returns the norms before clipping, ``[S]``.

    As torch's own clip (``foreach=True``), the norms of all ``S x P`` gradient slices are one
    ``_foreach_norm`` and the scaling ``S`` ``_foreach_mul_`` calls, about ``S + 8`` kernels whatever
    the number ``P`` of parameters (a loop over the parameters takes ``3 P``). Seed ``s``'s arithmetic
    does not depend on the other seeds: a seed's slice of a stacked gradient is its gradient alone.
    """
    grads = [p.grad for p in params if p.grad is not None]
    slices = [[g.view(num_seeds, -1)[s] for g in grads] for s in range(num_seeds)]  # [S][P] flat views
    norms = torch.stack(torch._foreach_norm([g for seed in slices for g in seed])).float()  # [S * P]
    norm = torch.linalg.vector_norm(norms.reshape(num_seeds, len(grads)), dim=1)
    coef = (max_norm / (norm + 1e-6)).clamp(max=1.0)
    for s, seed in enumerate(slices):
        torch._foreach_mul_(seed, coef[s].to(grads[0].dtype))
    return norm


class PPOAgent:
    """An actor-critic pair (one seed, or ``S`` seeds stacked) and the machinery that trains it with PPO.

    Args:
        actor: a probabilistic actor writing ``action`` and ``action_log_prob``
            (e.g. from :func:`gcl.models.make_agent_modules`).
        critic: a value operator writing ``state_value``.
        cfg: the PPO hyperparameters.
        seeds: one minibatch-shuffling seed per seed of the networks (``S = len(seeds)``; the
            networks' leading parameter dimension must be ``S`` when ``S > 1``).
        name: a label used in error messages (``student``, ``antagonist``, ``teacher``).
        compile: ``None`` (eager), or keyword arguments of :func:`torch.compile` for the minibatch
            step (forward, backward, clip, Adam). The first step runs eagerly (TorchRL's
            ``compile_with_warmup``).
        cudagraphs: replay the minibatch step as a CUDA graph (CUDA only; Adam is then capturable,
            its learning rate a device tensor).
        autocast: a key of :data:`AUTOCAST_DTYPES` (``"bf16"``): the minibatch step's loss (and so its
            backward) runs under ``torch.autocast`` in that dtype (the gradient clip, Adam and the
            parameters stay float32); ``None``: float32.
    """

    def __init__(self, actor, critic, cfg: PPOConfig = PPOConfig(), seeds: Sequence[int] = (0,), name: str = "agent",
                 compile=None, cudagraphs: bool = False, autocast: str | None = None):
        self.cfg = cfg
        self.name = name
        self.seeds = [int(s) for s in seeds]
        self.num_seeds = len(self.seeds)
        self.actor, self.critic = actor, critic
        self.entropy_bonus = self.cfg.entropy_coeff > 0
        self.loss = SeedwiseClipPPOLoss(
            actor, critic,
            clip_epsilon=self.cfg.clip_epsilon,
            entropy_bonus=False,  # added by the agent (SeedwiseClipPPOLoss)
            critic_coeff=self.cfg.critic_coeff,
            loss_critic_type=self.cfg.loss_critic_type,
            normalize_advantage=self.cfg.normalize_advantage,
            normalize_advantage_exclude_dims=(0,),  # per seed: a minibatch is [S, B]
            reduction="none",
        )
        self._log_clip = (math.log1p(-self.cfg.clip_epsilon), math.log1p(self.cfg.clip_epsilon))
        # what a minibatch carries: the keys the loss reads at the current step, plus the advantage
        # and value target GAE writes (so ClipPPOLoss never re-estimates them, and the next
        # observations and episode statistics are not gathered)
        keys = self.loss.tensor_keys
        self.minibatch_keys = list(dict.fromkeys(
            [key for key in self.loss.in_keys if not (isinstance(key, tuple) and key[0] == "next")]
            + [keys.advantage, keys.value_target]))
        self.params = list(self.loss.parameters())
        device = self.params[0].device
        if autocast is not None and autocast not in AUTOCAST_DTYPES:
            raise ValueError(f"autocast must be one of {', '.join(AUTOCAST_DTYPES)} or None, got {autocast!r}")
        self.autocast = None if autocast is None else (device.type, AUTOCAST_DTYPES[autocast])
        cudagraphs = bool(cudagraphs) and device.type == "cuda"
        # Adam's fused kernel updates every parameter in one launch per step and reads nothing on the host
        lr = torch.tensor(self.cfg.lr, device=device) if cudagraphs else self.cfg.lr
        self.optimizer = torch.optim.Adam(self.params, lr=lr, eps=1e-5, fused=True, capturable=cudagraphs)
        self._shuffle = [torch.Generator().manual_seed(s) for s in self.seeds]
        self.updates = 0
        self.scalar_names = [*(k for k in LOSS_KEYS if k != "loss_entropy" or self.entropy_bonus),
                             *(k for k in EXTRA_KEYS if k != "entropy" or self.entropy_bonus), "grad_norm"]
        self._minibatch_step = self._step
        if compile is not None:
            self._minibatch_step = compile_with_warmup(self._minibatch_step, warmup=1, **compile)
        if cudagraphs:
            self._minibatch_step = CudaGraphModule(self._minibatch_step, in_keys=[], out_keys=[], warmup=2,
                                                   device=device)

    # ------------------------------------------------------------------ train
    def set_progress(self, fraction: float) -> None:
        """Tell the agent how far training is (``[0, 1]``); anneals the learning rate if configured."""
        if self.cfg.anneal_lr:
            lr = self.cfg.lr * max(0.0, 1.0 - float(fraction))
            for group in self.optimizer.param_groups:
                if isinstance(group["lr"], torch.Tensor):
                    group["lr"].fill_(lr)
                else:
                    group["lr"] = lr

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """Run ``epochs`` PPO epochs on one collected batch; per seed, the mean training scalars.

        Args:
            batch: a collected batch ``[S * N, T]`` (seed-major env x time, time last) holding
                the observation keys, ``action``, ``action_log_prob``, and ``next`` with
                ``reward``, ``done``, ``terminated`` and the next observation.

        Returns:
            One dict per seed: ``loss_objective``, ``loss_critic``, ``loss_entropy``, ``entropy``,
            ``clip_fraction``, ``kl_approx``, ``grad_norm`` (means over the minibatch steps),
            ``advantage_std``, ``value_mean`` and ``lr``.

        Raises:
            TrainingDiverged: a loss or gradient norm of some seed is NaN/inf. Every seed's
                weights and optimiser state are put back to what they were before this update.

        The loop queues its minibatch steps without waiting for the device (finiteness and the
        scalars are read once, after the last epoch), so on a GPU the Python side runs ahead of
        the kernels.
        """
        s = self.num_seeds
        per_seed = batch.numel() // s
        mb = min(self.cfg.minibatch_size, per_seed)
        num_mb = max(1, per_seed // mb)
        before = self._snapshot()
        rows: list[torch.Tensor] = []  # per step: [S, k] scalars (on device)
        offsets = (torch.arange(s) * per_seed)[:, None]
        truncated = self.truncated_steps(batch)
        for epoch in range(self.cfg.epochs):
            if epoch == 0 or self.cfg.advantage_every_epoch:
                self.estimate_advantage(batch, truncated)
            # one shuffling gather per epoch, each seed's order from its own generator; minibatch i
            # is then the contiguous [S, mb] block i of the gathered batch (a view)
            order = torch.stack([torch.randperm(per_seed, generator=g) for g in self._shuffle]) + offsets
            order = to_device(order[:, : num_mb * mb].reshape(s, num_mb, mb).transpose(0, 1).reshape(-1), batch.device)
            flat = batch.select(*self.minibatch_keys, strict=False).reshape(-1)
            shuffled = flat[order].reshape(num_mb, s, mb)
            for i in range(num_mb):
                rows.append(self._minibatch_step(shuffled[i]).get("scalars"))  # a fresh tensor (a graph replay clones)
        # one host sync per update: a non-finite step (of any epoch; the steps after it ran on
        # non-finite weights) restores the weights and optimiser state of before this update and
        # raises, so no step of it is kept
        steps = torch.stack(rows)  # [steps, S, k]
        finite = torch.isfinite(steps).all(-1).all(0)
        if not bool(finite.all()):
            self._restore(before)
            raise TrainingDiverged(self._divergence_message(steps, finite, num_mb))
        self.updates += 1
        advantage = batch["advantage"].reshape(s, -1).float()
        value = batch["state_value"].reshape(s, -1).float()
        summary = torch.cat([steps.mean(0), advantage.std(1, correction=0)[:, None], value.mean(1)[:, None]], 1)
        lr = float(self.optimizer.param_groups[0]["lr"])
        results = []
        for seed, values in zip(self.seeds, summary.tolist()):
            result = dict(zip([*self.scalar_names, "advantage_std", "value_mean"], values))
            result["lr"] = lr
            bad = [k for k, v in result.items() if not math.isfinite(v)]
            if bad:
                raise TrainingDiverged(f"{self.name}: non-finite training scalars {', '.join(bad)} "
                                       f"at update {self.updates} (seed {seed})")
            results.append(result)
        return results

    @torch.no_grad()
    def truncated_steps(self, batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The steps of a collected batch ``[S * N, T]`` before its last where an episode was cut short
        (``done`` but not ``terminated``): their next observation is the one the episode stopped on, not
        the following step's restart, and GAE bootstraps from its value (a terminated step's next value
        is not used; elsewhere step ``t``'s next observation is step ``t + 1``'s, as TorchRL's shifted
        value estimation also assumes). Seed-major, ``K`` per seed (the most any seed has; fewer padded).

        Returns ``(env, step, valid)``, each ``[S * K]``: the steps' env rows and time indices, and which
        entries are steps rather than padding (padding points at the seed's first env's last step, whose
        next value is not replaced). One host read (``K``); :meth:`update` finds them once.
        """
        s, (rows, t) = self.num_seeds, batch.shape
        nxt = batch.get("next")
        done, terminated = nxt.get("done"), nxt.get("terminated")
        per_seed = (done & ~terminated).reshape(rows, t, -1).any(-1)[:, :-1].reshape(s, -1)  # [S, N * (T - 1)]
        counts = per_seed.sum(1)
        k = int(counts.max()) if per_seed.numel() else 0
        position = torch.argsort((~per_seed).to(torch.uint8), dim=1, stable=True)[:, :k]  # each seed's steps first
        valid = torch.arange(k, device=done.device) < counts[:, None]
        first_env = torch.arange(s, device=done.device)[:, None] * (rows // s)
        width = max(t - 1, 1)
        env = torch.where(valid, first_env + position // width, first_env)
        step = torch.where(valid, position % width, t - 1)
        return env.flatten(), step.flatten(), valid.flatten()

    @torch.no_grad()
    def estimate_advantage(self, batch: TensorDictBase,
                           truncated: tuple[torch.Tensor, ...] | None = None) -> TensorDictBase:
        """GAE of a collected batch ``[S * N, T]`` with the current critic: writes ``state_value``,
        ``advantage`` and ``value_target`` ``[S * N, T, 1]`` on the device: TorchRL's
        ``generalized_advantage_estimate``, the recursion over the ``T`` steps, which reads nothing on
        the host (its vectorised form, ``vec_generalized_advantage_estimate``, reads the trajectories'
        lengths there: six device syncs a call, each waiting for the minibatch steps queued before it).

        One critic pass over the batch's observations gives both the values and, shifted by one
        step, the next values: step ``t``'s next observation is step ``t + 1``'s observation except
        at the last step (its next observations are one more, small pass) and at ``truncated``
        (:meth:`truncated_steps`, found here if not given), where the next observation is the one an
        episode was cut short on and is valued on its own."""
        keys = self.critic.in_keys
        nxt = batch.get("next")
        value = self.critic(batch.select(*keys)).get("state_value")  # [N, T, 1]
        last = self.critic(nxt.select(*keys)[:, -1]).get("state_value")  # [N, 1]
        next_value = torch.cat([value[:, 1:], last[:, None]], 1)
        env, step, valid = self.truncated_steps(batch) if truncated is None else truncated
        if env.numel():
            ended = self.critic(nxt.select(*keys)[env, step]).get("state_value")  # seed-major [S * K, 1]
            next_value[env, step] = torch.where(valid[:, None], ended, next_value[env, step])
        advantage, target = generalized_advantage_estimate(
            self.cfg.gamma, self.cfg.gae_lambda, value, next_value, nxt.get("reward").to(value.dtype),
            nxt.get("done"), nxt.get("terminated"), time_dim=batch.ndim - 1)
        return batch.set("state_value", value).set("advantage", advantage).set("value_target", target)

    def _step(self, minibatch: TensorDictBase) -> TensorDict:
        """One Adam step on a minibatch ``[S, B]``; returns ``"scalars" [S, k]``: the :attr:`scalar_names`
        per seed (in a tensordict, the output ``CudaGraphModule`` captures)."""
        s = self.num_seeds
        self.optimizer.zero_grad(set_to_none=True)
        # no cast cache under autocast: a captured CUDA graph's every replay must cast the current weights
        precision = (contextlib.nullcontext() if self.autocast is None else
                     torch.autocast(self.autocast[0], dtype=self.autocast[1], cache_enabled=False))
        with precision:
            out = self.loss(minibatch)
        terms = {key: out[key].reshape(s, -1).mean(1) for key in LOSS_KEYS if key in out.keys()}  # [S] each
        if self.entropy_bonus:
            entropy = self.loss.sample_entropy.reshape(s, -1).mean(1)
            terms["loss_entropy"] = -self.cfg.entropy_coeff * entropy
        terms = [terms[key] for key in LOSS_KEYS if key in terms]
        torch.stack(terms).sum().backward()
        grad_norm = clip_grad_norm_per_seed(self.params, self.cfg.max_grad_norm, s)
        self.optimizer.step()
        lw = self.loss.sample_log_weight.reshape(s, -1)
        extra = {"clip_fraction": ((lw < self._log_clip[0]) | (lw > self._log_clip[1])).float().mean(1),
                 "kl_approx": self.loss.sample_kl.reshape(s, -1).float().mean(1)}
        if self.entropy_bonus:
            extra["entropy"] = entropy.detach().float()
        columns = [t.detach().float() for t in terms] + [extra[k] for k in EXTRA_KEYS if k in extra] + [grad_norm]
        return TensorDict({"scalars": torch.stack(columns, 1)})

    def _state_tensors(self) -> list[torch.Tensor]:
        """The tensors an update changes: parameters and Adam's state (in a fixed order)."""
        tensors = [p.data for p in self.params]
        for p in self.params:
            tensors += [v for v in self.optimizer.state.get(p, {}).values() if isinstance(v, torch.Tensor)]
        return tensors

    def _snapshot(self) -> list[torch.Tensor]:
        """Copies of :meth:`_state_tensors` (device tensors, no host sync)."""
        return [t.detach().clone() for t in self._state_tensors()]

    def _restore(self, snapshot: list[torch.Tensor]) -> None:
        """Put a :meth:`_snapshot` back in place (the same tensors: a captured CUDA graph stays valid).

        An Adam state made by this update's first step (none in the snapshot) is zeroed."""
        current = self._state_tensors()
        with torch.no_grad():
            for i, t in enumerate(current):
                t.copy_(snapshot[i]) if i < len(snapshot) else t.zero_()

    def _divergence_message(self, steps: torch.Tensor, finite: torch.Tensor, num_mb: int) -> str:
        """Where and how the first non-finite step of this update failed (``steps [n, S, k]``)."""
        bad_seeds = [self.seeds[i] for i in (~finite).nonzero().flatten().tolist()]
        seed = (~finite).nonzero()[0, 0]
        column = steps[:, seed]
        first = int((~torch.isfinite(column)).any(1).nonzero()[0, 0])
        epoch, minibatch = divmod(first, num_mb)
        values = column[first].tolist()
        where = f"at update {self.updates}, epoch {epoch}, minibatch {minibatch}"
        if self.num_seeds > 1:
            where += f" (seed {', '.join(map(str, bad_seeds))})"
        losses = [k for k in self.scalar_names if k.startswith("loss_")]
        loss = sum(values[: len(losses)])
        if not math.isfinite(loss):
            terms = ", ".join(f"{k}={v:.4g}" for k, v in zip(losses, values))
            return f"{self.name}: PPO loss is {loss} {where} ({terms})"
        return f"{self.name}: gradient norm is {values[-1]} {where}"

    # ------------------------------------------------------------- checkpoint
    def state_dict(self, seed_index: int | None = None) -> dict:
        """Network weights, optimiser state, shuffle RNGs and update counter: every seed's, or (``seed_index``)
        one seed's alone, in the layout of a one-seed agent (its parameters ``[1, ...]`` slices)."""
        state = {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "shuffle_rng": [g.get_state() for g in self._shuffle],
            "updates": self.updates,
        }
        if seed_index is None:
            return state
        return select_seed(self, state, seed_index)

    def load_state_dict(self, state: dict, strict: bool = True) -> None:
        self.actor.load_state_dict(state["actor"], strict=strict)
        self.critic.load_state_dict(state["critic"], strict=strict)
        optimizer = copy.deepcopy(state["optimizer"])
        for group in optimizer["param_groups"]:  # a capturable Adam keeps its lr a device tensor
            if isinstance(self.optimizer.param_groups[0]["lr"], torch.Tensor):
                group["lr"] = torch.as_tensor(float(group["lr"]), device=self.params[0].device)
            else:
                group["lr"] = float(group["lr"])
        # torch's Optimizer.load_state_dict keeps the given moment tensors (no copy): the deepcopy
        # keeps two agents loaded from one state from sharing (and co-updating) Adam's moments
        self.optimizer.load_state_dict(optimizer)
        rngs = state["shuffle_rng"]
        rngs = [rngs] if isinstance(rngs, torch.Tensor) else list(rngs)
        if len(rngs) != self.num_seeds:
            raise ValueError(f"{self.name}: the state has {len(rngs)} seeds, this agent {self.num_seeds}")
        for g, rng in zip(self._shuffle, rngs):
            g.set_state(rng)
        self.updates = int(state["updates"])


def _parameter_names(agent: PPOAgent) -> tuple[set[str], set[str]]:
    return ({n for n, _ in agent.actor.named_parameters()}, {n for n, _ in agent.critic.named_parameters()})


def select_seed(agent: PPOAgent, state: dict, index: int) -> dict:
    """Seed ``index``'s part of a :meth:`PPOAgent.state_dict` of every seed (parameters and Adam moments sliced)."""
    if agent.num_seeds == 1:
        return state
    pick = slice(index, index + 1)
    actor_params, critic_params = _parameter_names(agent)
    optimizer = {"param_groups": state["optimizer"]["param_groups"], "state": {
        k: {name: (v[pick].clone() if isinstance(v, torch.Tensor) and v.ndim else v) for name, v in per_param.items()}
        for k, per_param in state["optimizer"]["state"].items()}}
    return {
        "actor": {k: (v[pick].clone() if k in actor_params else v) for k, v in state["actor"].items()},
        "critic": {k: (v[pick].clone() if k in critic_params else v) for k, v in state["critic"].items()},
        "optimizer": optimizer,
        "shuffle_rng": [state["shuffle_rng"][index]],
        "updates": state["updates"],
    }


def join_seeds(agent: PPOAgent, states: Sequence[dict]) -> dict:
    """One state of every seed from one-seed states (the inverse of :func:`select_seed`)."""
    if len(states) == 1:
        return states[0]
    actor_params, critic_params = _parameter_names(agent)
    first = states[0]

    def cat(key, names):
        return {k: (torch.cat([s[key][k] for s in states]) if k in names else v) for k, v in first[key].items()}

    optimizer = {"param_groups": first["optimizer"]["param_groups"], "state": {
        k: {name: (torch.cat([s["optimizer"]["state"][k][name] for s in states])
                   if isinstance(v, torch.Tensor) and v.ndim else v) for name, v in per_param.items()}
        for k, per_param in first["optimizer"]["state"].items()}}
    updates = {int(s["updates"]) for s in states}
    if len(updates) != 1:
        raise ValueError(f"{agent.name}: the seeds' states are at different updates {sorted(updates)}")
    return {"actor": cat("actor", actor_params), "critic": cat("critic", critic_params), "optimizer": optimizer,
            "shuffle_rng": [rng for s in states for rng in
                            ([s["shuffle_rng"]] if isinstance(s["shuffle_rng"], torch.Tensor) else s["shuffle_rng"])],
            "updates": updates.pop()}
