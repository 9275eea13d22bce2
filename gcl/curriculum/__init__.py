"""Curricula: where each environment's next task comes from, and how tasks are scored.

Pieces (each usable on its own, with any TorchRL env that takes a task at reset):

* :mod:`gcl.curriculum.samplers`: :class:`TaskSampler` and the samplers of the
  methods (uniform real tasks, Manual CL's ordered window, the GCL teacher, and
  the epsilon-mixture that grounds the teacher in real tasks).
* :mod:`gcl.curriculum.transform`: :class:`CurriculumTransform`, the TorchRL
  transform that fills the reset ``task`` entry from a sampler and scores the
  finished tasks (episode returns, regret).
* :mod:`gcl.curriculum.grounded`: :func:`build_curriculum`, the trainer's factory
  from a ``configs/method/<name>.yaml`` node, and :class:`Curriculum`.

Slots and the batched envs. With ``M`` task slots the trainer runs ``M`` envs
(no antagonist) or ``2 M`` envs: ``[0, M)`` student, ``[M, 2M)`` antagonist;
env ``i`` and env ``i + M`` always play slot ``i``'s task (the paper runs 128
parallel environments, i.e. 64 slots with an antagonist). The teacher acts per
slot: a slot gets a new task as soon as both its student env and its antagonist
env have finished at least one episode on the current one (an env that finishes
first replays the same task meanwhile), so regret always compares the two agents
on the same task and every slot moves at the pace of its slower episode. The
teacher learns once per collector iteration (:meth:`Curriculum.update`, after the
agents' PPO updates) from the teacher steps completed during that iteration, so
its data is on-policy for the policy that acted and its updates keep pace with
the student's. See ``docs/gcl.md``.
"""

from gcl.curriculum.grounded import Curriculum, MethodConfig, build_curriculum
from gcl.curriculum.samplers import (EpsilonMixtureSampler, OrderedTaskSampler, TaskSampler,
                                     TeacherTaskSampler, UniformTaskSampler)
from gcl.curriculum.transform import CurriculumTransform

__all__ = [
    "Curriculum", "CurriculumTransform", "EpsilonMixtureSampler", "MethodConfig", "OrderedTaskSampler",
    "TaskSampler", "TeacherTaskSampler", "UniformTaskSampler", "build_curriculum",
]
