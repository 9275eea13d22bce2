"""GCL's curriculum pieces on a TorchRL env that is not BARN.

``GoalReachEnv`` is a tiny batched 1-D goal-reaching env whose task is the
target position, given at reset under ``"task"`` (shape ``[N, 1]``). The
example wires it to the two reusable parts of :mod:`gcl`:

* :class:`gcl.curriculum.CurriculumTransform` with two agents per slot: envs
  ``[0, M)`` are driven by a "student" controller, envs ``[M, 2M)`` by a
  stronger "antagonist"; each slot's task is scored once both finished an
  episode on it, with the flexible regret;
* a custom :class:`gcl.curriculum.TaskSampler` (``RegretSeekingSampler``)
  that proposes targets where the measured regret was high, and the plain
  TensorDict regret functions of :mod:`gcl.regret`.

The loop is a training loop without the learning: iterations of TorchRL's
``step_and_maybe_reset``, then the curriculum's iteration boundary
(``CurriculumTransform.end_iteration``: finished tasks to the sampler, the next
ones out of it) and a TorchRL partial reset of the envs whose slot got a new
task.

Run: ``python examples/curriculum_any_env.py``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv

from gcl.curriculum import CurriculumTransform, TaskSampler
from gcl.regret import compute_regret, episode_stats


class GoalReachEnv(EnvBase):
    """A point on a line driven to a target: ``x += step_size * action`` per step.

    Observation ``observation [N, 2] = (x, target - x)``; action ``[N, 1]`` in
    ``[-1, 1]``; reward ``-|target - x|`` per step plus ``success_bonus`` on
    arrival (within ``tolerance``); episodes end on arrival or after ``max_steps``.
    Reset reads ``task [N, 1]`` (the target, metres) for the envs being reset;
    other rows are ignored. Without a task the target is drawn uniformly in
    ``[-1, 1]``.
    """

    def __init__(self, num_envs: int, max_steps: int = 30, step_size: float = 0.1, tolerance: float = 0.05,
                 success_bonus: float = 5.0, seed: int = 0):
        super().__init__(batch_size=torch.Size([num_envs]))
        self.max_steps, self.step_size, self.tolerance, self.success_bonus = max_steps, step_size, tolerance, success_bonus
        self.observation_spec = Composite(observation=Unbounded((num_envs, 2)), shape=(num_envs,))
        self.state_spec = Composite(task=Unbounded((num_envs, 1)), shape=(num_envs,))
        self.action_spec = Bounded(-1.0, 1.0, (num_envs, 1))
        self.reward_spec = Unbounded((num_envs, 1))
        self.x = torch.zeros(num_envs)
        self.target = torch.zeros(num_envs)
        self.steps = torch.zeros(num_envs, dtype=torch.long)
        self._rng = torch.Generator().manual_seed(seed)

    def _obs(self) -> torch.Tensor:
        return torch.stack([self.x, self.target - self.x], -1)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        n = self.batch_size[0]
        mask = torch.ones(n, dtype=torch.bool)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(n)
        target = torch.rand(n, generator=self._rng) * 2 - 1
        if tensordict is not None and "task" in tensordict.keys():
            target = tensordict["task"].reshape(n)
        self.target = torch.where(mask, target, self.target)
        self.x = torch.where(mask, torch.zeros(n), self.x)
        self.steps = torch.where(mask, torch.zeros_like(self.steps), self.steps)
        done = torch.zeros(n, 1, dtype=torch.bool)
        return TensorDict({"observation": self._obs(), "done": done, "terminated": done.clone(),
                           "truncated": done.clone()}, batch_size=self.batch_size)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict["action"].reshape(-1).clamp(-1, 1)
        self.x = self.x + self.step_size * action
        self.steps += 1
        gap = (self.target - self.x).abs()
        arrived = gap < self.tolerance
        truncated = (self.steps >= self.max_steps) & ~arrived
        reward = -gap + self.success_bonus * arrived
        return TensorDict({"observation": self._obs(), "reward": reward[:, None],
                           "terminated": arrived[:, None], "truncated": truncated[:, None],
                           "done": (arrived | truncated)[:, None]}, batch_size=self.batch_size)

    def _set_seed(self, seed: int | None) -> None:
        self._rng.manual_seed(int(seed or 0))


class RegretSeekingSampler(TaskSampler):
    """Targets from a fixed candidate grid, drawn with probability ``softmax(regret / temperature)``.

    ``observe`` keeps a running mean of the regret measured on each candidate.
    """

    def __init__(self, candidates: torch.Tensor, temperature: float = 0.5, seed: int = 0):
        self.candidates = candidates
        self.score = torch.zeros(len(candidates))
        self.temperature = temperature
        self.rng = torch.Generator().manual_seed(seed)

    def sample(self, slots: torch.Tensor) -> TensorDict:
        k = slots.numel()
        probs = torch.softmax(self.score / self.temperature, 0)
        index = torch.multinomial(probs, k, replacement=True, generator=self.rng)
        return TensorDict({"task": self.candidates[index, None], "candidate": index,
                           "is_real": torch.zeros(k, dtype=torch.bool)}, batch_size=[k])

    def observe(self, outcome: TensorDictBase) -> None:
        index = outcome["sample", "candidate"]
        self.score[index] = 0.8 * self.score[index] + 0.2 * outcome["regret"]


class GainPolicy(nn.Module):
    """``action = clip(gain * (target - x))``; ``gain [N]`` differs between student and antagonist envs."""

    def __init__(self, gain: torch.Tensor):
        super().__init__()
        self.register_buffer("gain", gain)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return (self.gain[:, None] * observation[:, 1:]).clamp(-1, 1)


def main(num_slots: int = 8, steps: int = 300, steps_per_iteration: int = 10, seed: int = 0) -> dict[str, float]:
    """Roll the curriculum for ``steps`` steps in iterations; returns the mean regret and tasks scored."""
    torch.manual_seed(seed)
    sampler = RegretSeekingSampler(torch.linspace(-1.0, 1.0, 9), seed=seed)
    transform = CurriculumTransform(sampler, num_slots, agents_per_slot=2, task_shape=(1,),
                                    task_dtype=torch.float32, regret="flexible", index_key=None)
    env = TransformedEnv(GoalReachEnv(2 * num_slots, seed=seed), transform)
    gains = torch.cat([torch.full((num_slots,), 1.5), torch.full((num_slots,), 10.0)])  # student, antagonist
    policy = TensorDictModule(GainPolicy(gains), in_keys=["observation"], out_keys=["action"])
    td = env.reset()
    scored = regret_sum = given = 0.0
    for _ in range(steps // steps_per_iteration):
        for _ in range(steps_per_iteration):
            _, td = env.step_and_maybe_reset(policy(td))
        _, restart = transform.end_iteration()  # the iteration boundary
        if restart is not None:  # the slots with a new task start it now
            td = env.reset(td.set("_reset", restart.unsqueeze(-1)))
        logs, _ = transform.pop_log()
        scored += logs.get("tasks_finished", 0.0)
        regret_sum += logs.get("regret", 0.0) * logs.get("tasks_finished", 0.0)
        given += logs.get("tasks_given", 0.0)

    # regret is a plain TensorDict function too: score two agents' raw returns directly
    stats = TensorDict({"student": episode_stats(torch.tensor([[1.0, 3.0]])),
                        "antagonist": episode_stats(torch.tensor([[4.0, 6.0]]))}, batch_size=[1])
    direct = float(compute_regret(stats, "flexible")["regret"][0])  # 6 - mean(1, 3) = 4
    result = {"tasks_scored": scored, "mean_regret": regret_sum / max(scored, 1.0), "tasks_given": given,
              "direct_regret": direct}
    for key, value in result.items():
        print(f"{key}: {value:.3f}")
    print("candidate scores:", [round(float(s), 2) for s in sampler.score])
    return result


if __name__ == "__main__":
    main()
