"""Curricula: where each environment's next task comes from, and how tasks are scored.

Pieces (each usable on its own, with any TorchRL env that takes a task at reset):

* :mod:`gcl.curriculum.samplers`: :class:`TaskSampler` and the samplers of the
  methods (uniform real tasks, Manual CL's ordered window, the GCL teacher, and
  the epsilon-mixture that grounds the teacher in real tasks).
* :mod:`gcl.curriculum.transform`: :class:`CurriculumTransform`, the TorchRL
  transform that fills the reset ``task`` entry from a sampler and scores the
  finished tasks (episode returns, regret).
* :mod:`gcl.curriculum.methods`: :func:`build_curriculum`, the trainer's factory
  from a ``configs/method/<name>.yaml`` node, and :class:`Curriculum`.

Slots and the batched envs. With ``M`` task slots the trainer runs ``M`` envs
(no antagonist) or ``2 M`` envs: ``[0, M)`` student, ``[M, 2M)`` antagonist;
env ``i`` and env ``i + M`` always play slot ``i``'s task (the paper runs 128
parallel environments, i.e. 64 slots with an antagonist). A slot's task is
finished once both its student env and its antagonist env have finished at least
one episode on it (an env that finishes first replays the same task meanwhile),
so regret always compares the two agents on the same task. The teacher acts at
the iteration boundary (:meth:`Curriculum.update`, once per collector iteration,
after the agents' PPO updates): the finished tasks update its state, it learns
from the decisions they complete, then it chooses the finished slots' next tasks,
which their envs start at once (until then they replay the finished task). Base
RL and Manual CL draw each episode's task on the device as the episode ends.
See :mod:`gcl.curriculum.transform` and ``docs/gcl.md``.
"""

from gcl.curriculum.methods import Curriculum, MethodConfig, build_curriculum
from gcl.curriculum.samplers import (EpsilonMixtureSampler, OrderedTaskSampler, TaskSampler,
                                     TeacherTaskSampler, UniformTaskSampler)
from gcl.curriculum.transform import CurriculumTransform

__all__ = [
    "Curriculum", "CurriculumTransform", "EpsilonMixtureSampler", "MethodConfig", "OrderedTaskSampler",
    "TaskSampler", "TeacherTaskSampler", "UniformTaskSampler", "build_curriculum",
]
