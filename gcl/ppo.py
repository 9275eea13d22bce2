"""PPO learner: TorchRL's ClipPPOLoss + GAE + Adam over shuffled minibatch epochs.

:class:`PPOAgent` owns an actor/critic pair and updates it from one collected
batch at a time, in the manner of TorchRL's ``sota-implementations/ppo``:
per epoch, advantages are recomputed with the current critic, the keys the
loss reads are flattened and shuffled in one gather, the shuffled batch is cut
into contiguous minibatches, and each minibatch takes one clipped-gradient Adam
step on ``loss_objective + loss_critic + loss_entropy``.

The same class trains the student, the antagonist and (with its own config)
the GCL teacher.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl import compile_with_warmup
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from barn_nav.sim.config import check_fields, setting

#: loss terms summed into the optimised loss (ClipPPOLoss output keys)
LOSS_KEYS: tuple[str, ...] = ("loss_objective", "loss_critic", "loss_entropy")
#: other ClipPPOLoss outputs averaged into the training scalars
EXTRA_KEYS: tuple[str, ...] = ("entropy", "clip_fraction", "kl_approx")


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
    max_grad_norm: float = setting(1.0, gt=0)
    anneal_lr: bool = False

    def __post_init__(self):
        check_fields(self)


class PPOAgent:
    """An actor-critic pair and the machinery that trains it with PPO.

    Args:
        actor: a probabilistic actor writing ``action`` and ``action_log_prob``
            (e.g. from :func:`gcl.models.make_agent_modules`).
        critic: a value operator writing ``state_value``.
        cfg: the PPO hyperparameters.
        seed: seed of the minibatch shuffling generator (saved in :meth:`state_dict`).
        name: a label used in error messages (``student``, ``antagonist``, ``teacher``).
        compile: ``None`` (eager), or keyword arguments of :func:`torch.compile` (e.g.
            ``{"mode": "reduce-overhead"}``) for the minibatch loss; its backward is then the
            compiled one too. The first minibatch runs eagerly (TorchRL's ``compile_with_warmup``).
    """

    def __init__(self, actor, critic, cfg: PPOConfig = PPOConfig(), seed: int = 0, name: str = "agent", compile=None):
        self.cfg = cfg
        self.name = name
        self.actor, self.critic = actor, critic
        self.advantage = GAE(
            gamma=self.cfg.gamma, lmbda=self.cfg.gae_lambda, value_network=critic, average_gae=False
        )
        self.loss = ClipPPOLoss(
            actor, critic,
            clip_epsilon=self.cfg.clip_epsilon,
            entropy_bonus=self.cfg.entropy_coeff > 0,
            entropy_coeff=self.cfg.entropy_coeff,
            critic_coeff=self.cfg.critic_coeff,
            loss_critic_type=self.cfg.loss_critic_type,
            normalize_advantage=self.cfg.normalize_advantage,
        )
        # what a minibatch carries: the keys the loss reads at the current step, plus the advantage
        # and value target GAE writes (so ClipPPOLoss never re-estimates them, and the next
        # observations and episode statistics are not gathered)
        keys = self.loss.tensor_keys
        self.minibatch_keys = list(dict.fromkeys(
            [key for key in self.loss.in_keys if not (isinstance(key, tuple) and key[0] == "next")]
            + [keys.advantage, keys.value_target]))
        # on CUDA, Adam's fused kernel updates every parameter in one launch per step
        on_cuda = all(p.is_cuda for p in self.loss.parameters())
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=self.cfg.lr, eps=1e-5, fused=on_cuda or None)
        self._shuffle = torch.Generator()
        self._shuffle.manual_seed(int(seed))
        self.updates = 0
        self._minibatch_loss = self._loss_of
        if compile is not None:
            self._minibatch_loss = compile_with_warmup(self._loss_of, warmup=1, **compile)

    # ------------------------------------------------------------------ train
    def set_progress(self, fraction: float) -> None:
        """Tell the agent how far training is (``[0, 1]``); anneals the learning rate if configured."""
        if self.cfg.anneal_lr:
            lr = self.cfg.lr * max(0.0, 1.0 - float(fraction))
            for group in self.optimizer.param_groups:
                group["lr"] = lr

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Run ``epochs`` PPO epochs on one collected batch and return mean training scalars.

        Args:
            batch: a collector batch ``[N, T]`` (env x time, time last) holding the
                observation keys, ``action``, ``action_log_prob``, and ``next`` with
                ``reward``, ``done``, ``terminated`` and the next observation.

        Returns:
            ``loss_objective``, ``loss_critic``, ``loss_entropy``, ``entropy``,
            ``clip_fraction``, ``kl_approx``, ``grad_norm``, ``advantage_std``,
            ``value_mean``, ``lr`` (means over every minibatch step).

        Raises:
            TrainingDiverged: a loss or gradient norm is NaN/inf. The weights and the
                optimiser state are put back to what they were before this update.

        The loop queues its minibatch steps without waiting for the device (finiteness is
        checked once per epoch, the scalars are read once per update), so on a GPU the
        Python side runs ahead of the kernels.
        """
        numel = batch.numel()
        mb = min(self.cfg.minibatch_size, numel)
        num_mb = max(1, numel // mb)
        params = list(self.loss.parameters())
        before = self._snapshot(params)
        rows: list[torch.Tensor] = []  # per step: the loss terms, then the other scalars (on device)
        for epoch in range(self.cfg.epochs):
            with torch.no_grad():
                self.advantage(batch)
            # one shuffling gather per epoch; the minibatches are then contiguous slices (views)
            order = torch.randperm(numel, generator=self._shuffle).to(batch.device)
            shuffled = batch.select(*self.minibatch_keys, strict=False).reshape(-1)[order]
            for i in range(num_mb):
                out = self._minibatch_loss(shuffled[i * mb : (i + 1) * mb])
                self.optimizer.zero_grad(set_to_none=True)
                out["loss"].backward()
                grad_norm = nn.utils.clip_grad_norm_(params, self.cfg.max_grad_norm)
                self.optimizer.step()
                rows.append(torch.cat([out["scalars"], grad_norm.detach().float().reshape(1)]))
            # one host sync per epoch: a non-finite step restores the weights and optimiser
            # state of before this update and raises, so no step of it is kept
            steps = torch.stack(rows)
            if not bool(torch.isfinite(steps).all()):
                self._restore_snapshot(params, before)
                raise TrainingDiverged(self._divergence_message(steps, out, num_mb))
        self.updates += 1
        names = [key for key in (*LOSS_KEYS, *EXTRA_KEYS) if key in out.keys()]
        names += ["grad_norm", "advantage_std", "value_mean"]
        summary = torch.cat([steps.mean(0), batch["advantage"].std(correction=0).reshape(1).float(),
                             batch["state_value"].mean().reshape(1).float()])
        result = dict(zip(names, summary.tolist()))
        result["lr"] = float(self.optimizer.param_groups[0]["lr"])
        if not all(math.isfinite(v) for v in result.values()):
            bad = [k for k, v in result.items() if not math.isfinite(v)]
            raise TrainingDiverged(f"{self.name}: non-finite training scalars {', '.join(bad)} at update {self.updates}")
        return result

    def _loss_of(self, minibatch: TensorDictBase) -> TensorDictBase:
        """ClipPPOLoss's output on one minibatch, plus ``loss`` (the sum of its :data:`LOSS_KEYS`)
        and ``scalars`` ``[k]`` (detached: the loss terms, then the :data:`EXTRA_KEYS` present)."""
        out = self.loss(minibatch)
        terms = [out[key] for key in LOSS_KEYS if key in out.keys()]
        extra = [out[key] for key in EXTRA_KEYS if key in out.keys()]
        out.set("loss", sum(terms))
        return out.set("scalars", torch.stack([t.detach().float().reshape(()) for t in (*terms, *extra)]))

    def _snapshot(self, params: list[torch.Tensor]) -> tuple[list[torch.Tensor], dict]:
        """Copies of the parameters and of the optimiser state (device tensors, no host sync)."""
        return [p.detach().clone() for p in params], copy.deepcopy(self.optimizer.state_dict())

    def _restore_snapshot(self, params: list[torch.Tensor], snapshot) -> None:
        weights, optimizer = snapshot
        with torch.no_grad():
            for p, w in zip(params, weights):
                p.copy_(w)
        self.optimizer.load_state_dict(optimizer)

    def _divergence_message(self, steps: torch.Tensor, out, num_mb: int) -> str:
        """Where and how the first non-finite step of this update failed (``steps [S, k]``)."""
        losses = [key for key in LOSS_KEYS if key in out.keys()]
        first = int((~torch.isfinite(steps)).any(1).nonzero()[0, 0])
        epoch, minibatch = divmod(first, num_mb)
        values = steps[first].tolist()
        where = f"at update {self.updates}, epoch {epoch}, minibatch {minibatch}"
        loss = sum(values[: len(losses)])
        if not math.isfinite(loss):
            terms = ", ".join(f"{k}={v:.4g}" for k, v in zip(losses, values))
            return f"{self.name}: PPO loss is {loss} {where} ({terms})"
        return f"{self.name}: gradient norm is {values[-1]} {where}"

    # ------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict:
        """Network weights, optimiser state, shuffle RNG and update counter."""
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "shuffle_rng": self._shuffle.get_state(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict, strict: bool = True) -> None:
        self.actor.load_state_dict(state["actor"], strict=strict)
        self.critic.load_state_dict(state["critic"], strict=strict)
        # torch's Optimizer.load_state_dict keeps the given moment tensors (no copy): copy them so
        # that two agents loaded from one state do not share (and co-update) Adam's moments
        self.optimizer.load_state_dict(copy.deepcopy(state["optimizer"]))
        self._shuffle.set_state(state["shuffle_rng"])
        self.updates = int(state["updates"])
