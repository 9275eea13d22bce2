"""The GCL teacher: a PPO agent whose action is a task latent and whose reward is regret.

The teacher's MDP (paper Sec. III-A/IV-A) runs once per *task slot* (see
:mod:`gcl.curriculum`): at step t it observes the last ``history`` pairs
``(latent of a task played, student return on it)``, acts with a latent
``z [D]`` from a diagonal Gaussian policy, the slot plays ``G(z)``, and the
reward is the regret on that task. Observation layout, shape ``[H * (D + 1)]``::

    [latent_{t-1} (D), return_{t-1} (1), latent_{t-2}, return_{t-2}, ...]

newest first, zero-padded until H tasks have been played. The latent recorded
is the VAE posterior mean of the task actually played (a real task drawn by
grounding, or the repaired decode of ``z``), so the state always describes
what the student saw. Options reproduce the paper's ablations and CLUTR:

* ``task_in_state="noise"`` (GCL w/o task): the latent is replaced by
  ``xi ~ N(0, I)``;
* ``perf_in_state="noise"`` (GCL w/o performance): the return is replaced by
  ``eta ~ U(0, 1)``;
* ``state="constant"`` (CLUTR): the observation is always zeros, which makes
  the teacher a stateless (bandit) policy over latents.

Learning uses :class:`gcl.ppo.PPOAgent` (TorchRL ``ClipPPOLoss`` + ``GAE``) on
the transitions completed since the last update, each a one-step segment
``(s_t, z_t, regret_t, s_{t+1})`` bootstrapped from ``V(s_{t+1})`` (the
teacher's MDP never terminates). Only steps whose task came from the policy
are learned from; a grounded (real) step updates the state but is not the
teacher's action.
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, ValueOperator

from barn_nav.sim.config import check_fields, setting
from gcl.ppo import PPOAgent, PPOConfig
from gcl.transfer import to_device

STATE_KINDS = ("history", "constant")
TASK_IN_STATE = ("latent", "noise")
PERF_IN_STATE = ("return", "noise")


@dataclasses.dataclass(frozen=True)
class TeacherConfig:
    """The teacher's state, networks and PPO settings (paper Table I: lr 1e-4, 10 epochs, gamma 0.99).

    Attributes:
        history: number of (latent, return) pairs in the observation (paper: 1).
        state: ``history`` or ``constant`` (zeros: a bandit, CLUTR).
        task_in_state: ``latent`` or ``noise`` (N(0, I), GCL w/o task).
        perf_in_state: ``return`` or ``noise`` (U(0, 1), GCL w/o performance).
        return_scale: the student return is divided by this in the observation.
        hidden: widths of the actor and critic MLPs.
        init_scale: initial policy standard deviation (1 = the VAE prior's: the teacher starts at
            N(0, I)).
        ppo: PPO hyperparameters of the teacher (paper Table I: lr 1e-4, 10 epochs; no entropy bonus).
    """

    history: int = setting(1, ge=1)
    state: str = setting("history", choices=STATE_KINDS)
    task_in_state: str = setting("latent", choices=TASK_IN_STATE)
    perf_in_state: str = setting("return", choices=PERF_IN_STATE)
    return_scale: float = setting(1.0, gt=0)
    hidden: tuple[int, ...] = setting((128, 128), ge=1)
    init_scale: float = setting(1.0, gt=0)
    ppo: PPOConfig = PPOConfig(lr=1e-4, epochs=10, minibatch_size=256, entropy_coeff=0.0)

    def __post_init__(self):
        check_fields(self)


class Teacher:
    """The teacher's policy, value, per-slot state and transition buffer.

    Not an ``nn.Module``: its networks, optimiser and PPO loss belong to ``self.agent``
    (:class:`~gcl.ppo.PPOAgent`, built on ``device``), and :meth:`state_dict` carries all of its
    state (weights, Adam moments, the slots' histories, the noise generator).

    Args:
        latent_dim: D, the VAE latent size (the action size).
        num_slots: M, task slots (each has its own teacher state).
        cfg: a :class:`TeacherConfig`.
        device: where the networks and state live.
        seed: seeds the policy sampling, ablation noise and PPO shuffling.
    """

    def __init__(self, latent_dim: int, num_slots: int, cfg: TeacherConfig = TeacherConfig(),
                 device=None, seed: int = 0):
        self.cfg, self.latent_dim, self.num_slots = cfg, latent_dim, num_slots
        self.device = torch.device(device or "cpu")
        self.pair_dim = latent_dim + 1
        self.obs_dim = cfg.history * self.pair_dim
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            policy_mlp = MLP(in_features=self.obs_dim, out_features=2 * latent_dim, num_cells=list(cfg.hidden),
                             activation_class=nn.Tanh)
            critic_mlp = MLP(in_features=self.obs_dim, out_features=1, num_cells=list(cfg.hidden),
                             activation_class=nn.Tanh)
        # start at the VAE prior: loc ~ 0, std = init_scale
        nn.init.zeros_(policy_mlp[-1].bias)
        policy_mlp[-1].weight.data.mul_(0.01)
        policy_net = nn.Sequential(policy_mlp, NormalParamExtractor(scale_mapping=f"biased_softplus_{cfg.init_scale}"))
        actor = ProbabilisticActor(
            TensorDictModule(policy_net, in_keys=["observation"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"], distribution_class=IndependentNormal,
            return_log_prob=True, default_interaction_type="random",
        )
        critic = ValueOperator(critic_mlp, in_keys=["observation"])
        self.agent = PPOAgent(actor.to(self.device), critic.to(self.device), cfg.ppo, seeds=(seed,), name="teacher")
        self.noise = torch.Generator(device="cpu").manual_seed(seed + 1)
        #: per-slot (latent, return) pairs, newest first: ``[M, H, D + 1]``
        self.history = torch.zeros(num_slots, cfg.history, self.pair_dim, device=self.device)
        self._transitions: list[TensorDict] = []

    # ------------------------------------------------------------------ state
    def observation(self, slots: torch.Tensor) -> torch.Tensor:
        """Teacher observation of ``slots [k]`` -> ``[k, H * (D + 1)]``."""
        obs = self.history[to_device(slots, self.device)].flatten(-2)
        return torch.zeros_like(obs) if self.cfg.state == "constant" else obs

    def record(self, slots: torch.Tensor, latent: torch.Tensor, student_return: torch.Tensor) -> None:
        """Push ``(latent [k, D], return [k])`` of the tasks just played onto the slots' histories.

        The ablations' noise replaces the latent / the return here.
        """
        k = slots.numel()
        latent = to_device(latent, self.device, torch.float32)
        perf = to_device(student_return, self.device, torch.float32) / self.cfg.return_scale
        if self.cfg.task_in_state == "noise":
            latent = to_device(torch.randn(k, self.latent_dim, generator=self.noise), self.device)
        if self.cfg.perf_in_state == "noise":
            perf = to_device(torch.rand(k, generator=self.noise), self.device)
        pair = torch.cat([latent, perf[:, None]], -1)
        slots = to_device(slots, self.device)
        self.history[slots] = torch.cat([pair[:, None], self.history[slots, :-1]], 1)

    # ----------------------------------------------------------------- acting
    @torch.no_grad()
    def act(self, slots: torch.Tensor) -> TensorDict:
        """Sample latents for ``slots [k]``: TensorDict[k] with ``observation``, ``action [k, D]``, ``action_log_prob``."""
        k = slots.numel()
        td = TensorDict({"observation": self.observation(slots)}, batch_size=[k], device=self.device)
        if k == 0:  # distributions reject empty batches
            td["action"] = torch.zeros(0, self.latent_dim, device=self.device)
            td["action_log_prob"] = torch.zeros(0, device=self.device)
            return td
        # a draw of the policy's distribution, as the actor's own sampling draws it (``rsample`` where the
        # distribution has one), without reading TorchRL's process-wide interaction type: a loss's forward
        # sets that to deterministic, and the curriculum may run beside the agents' updates
        # (``trainer.overlap_curriculum``)
        dist = self.agent.actor.get_dist(td)
        action = dist.rsample() if dist.has_rsample else dist.sample()
        td["action"] = action
        td["action_log_prob"] = dist.log_prob(action)
        return td

    def add_transitions(self, acted: TensorDictBase, regret: torch.Tensor, next_observation: torch.Tensor) -> None:
        """Store completed teacher steps: ``acted`` from :meth:`act`, their ``regret [k]`` and next observation."""
        k = acted.batch_size[0]
        if k == 0:
            return
        td = acted.select("observation", "action", "action_log_prob").apply(
            lambda x: to_device(x, self.device, copy=True), device=self.device)
        false = torch.zeros(k, 1, dtype=torch.bool, device=self.device)
        td["next"] = TensorDict({
            "observation": to_device(next_observation, self.device),
            "reward": to_device(regret, self.device, torch.float32)[:, None],
            "done": false, "terminated": false, "truncated": false,
        }, batch_size=[k])
        self._transitions.append(td)

    @property
    def pending(self) -> int:
        """Completed transitions waiting for the next :meth:`update`."""
        return sum(t.batch_size[0] for t in self._transitions)

    def update(self) -> dict[str, float]:
        """One PPO update on the stored transitions (then cleared); ``{}`` if there are none.

        Returns the PPO scalars prefixed ``teacher/`` plus ``teacher/return``
        (mean regret reward) and ``teacher/transitions``.
        """
        if not self._transitions:
            return {}
        batch = torch.cat(self._transitions).unsqueeze(-1)  # [K, 1]: one-step segments
        self._transitions = []
        stats = self.agent.update(batch)[0]
        out = {f"teacher/{k}": v for k, v in stats.items()}
        out["teacher/return"] = float(batch["next", "reward"].mean())
        out["teacher/transitions"] = float(batch.batch_size[0])
        return out

    # ------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict:
        return {"agent": self.agent.state_dict(), "history": self.history.clone(),
                "noise_rng": self.noise.get_state()}

    def load_state_dict(self, state: dict, strict: bool = True):
        self.agent.load_state_dict(state["agent"], strict=strict)
        self.history.copy_(state["history"])
        self.noise.set_state(state["noise_rng"])
