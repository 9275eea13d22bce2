"""The teacher's state (previous task latent and student return), ablation noise, and PPO learning."""

import dataclasses

import pytest
import torch

from barn_nav.sim.config import SettingError
from gcl.ppo import PPOConfig
from gcl.teacher import Teacher, TeacherConfig

D = 8


def test_state_is_the_previous_task_and_return_zero_padded():
    teacher = Teacher(D, num_slots=3, cfg=TeacherConfig(history=2, return_scale=10.0), seed=0)
    slots = torch.tensor([0, 2])
    assert torch.equal(teacher.observation(torch.arange(3)), torch.zeros(3, 2 * (D + 1)))
    lat1, lat2 = torch.randn(2, D), torch.randn(2, D)
    teacher.record(slots, lat1, torch.tensor([5.0, -20.0]))
    obs = teacher.observation(slots)
    assert torch.allclose(obs[:, :D], lat1)
    assert torch.allclose(obs[:, D], torch.tensor([0.5, -2.0]))  # return / return_scale
    assert torch.equal(obs[:, D + 1 :], torch.zeros(2, D + 1))  # older pair still zero-padded
    teacher.record(slots, lat2, torch.tensor([1.0, 2.0]))
    obs = teacher.observation(slots)
    assert torch.allclose(obs[:, :D], lat2) and torch.allclose(obs[:, D + 1 : 2 * D + 1], lat1)
    assert torch.equal(teacher.observation(torch.tensor([1])), torch.zeros(1, 2 * (D + 1)))  # untouched slot


def test_constant_state_is_a_bandit():
    teacher = Teacher(D, 2, TeacherConfig(state="constant"), seed=0)
    teacher.record(torch.arange(2), torch.randn(2, D), torch.ones(2))
    assert torch.equal(teacher.observation(torch.arange(2)), torch.zeros(2, D + 1))


def test_wo_task_latent_noise_is_standard_normal():
    teacher = Teacher(D, 4000, TeacherConfig(task_in_state="noise"), seed=0)
    slots = torch.arange(4000)
    teacher.record(slots, torch.full((4000, D), 7.0), torch.full((4000,), 3.0))
    obs = teacher.observation(slots)
    xi = obs[:, :D]
    assert abs(float(xi.mean())) < 0.03 and abs(float(xi.std()) - 1.0) < 0.03
    assert torch.allclose(obs[:, D], torch.full((4000,), 3.0))  # the return is kept


def test_wo_perf_return_noise_is_uniform_01():
    teacher = Teacher(D, 4000, TeacherConfig(perf_in_state="noise"), seed=0)
    slots = torch.arange(4000)
    lat = torch.randn(4000, D)
    teacher.record(slots, lat, torch.full((4000,), 50.0))
    obs = teacher.observation(slots)
    eta = obs[:, D]
    assert float(eta.min()) >= 0.0 and float(eta.max()) <= 1.0
    assert abs(float(eta.mean()) - 0.5) < 0.02 and abs(float(eta.var()) - 1 / 12) < 0.01
    assert torch.allclose(obs[:, :D], lat)  # the latent is kept


def test_initial_policy_is_the_vae_prior():
    teacher = Teacher(D, 2000, TeacherConfig(), seed=0)
    z = teacher.act(torch.arange(2000))["action"]
    assert z.shape == (2000, D)
    assert abs(float(z.mean())) < 0.05 and abs(float(z.std()) - 1.0) < 0.05


def test_ppo_moves_the_policy_towards_high_regret():
    # a bandit whose "regret" is z[0]: PPO must push the mean latent's first coordinate up
    cfg = TeacherConfig(ppo=dataclasses.replace(TeacherConfig.ppo, lr=1e-2, minibatch_size=64))
    teacher = Teacher(D, 64, cfg, seed=0)
    slots = torch.arange(64)
    start = float(teacher.act(slots)["action"][:, 0].mean())
    for _ in range(5):
        acted = teacher.act(slots)
        teacher.add_transitions(acted, acted["action"][:, 0], teacher.observation(slots))
        assert teacher.pending == 64
        logs = teacher.update()
        assert teacher.pending == 0 and logs["teacher/transitions"] == 64.0
    end = float(teacher.act(slots)["action"][:, 0].mean())
    assert end > start + 0.5


def test_update_without_transitions_is_a_no_op_and_state_round_trips():
    teacher = Teacher(D, 2, TeacherConfig(), seed=0)
    assert teacher.update() == {}
    teacher.record(torch.arange(2), torch.randn(2, D), torch.ones(2))
    other = Teacher(D, 2, TeacherConfig(), seed=5)
    other.load_state_dict(teacher.state_dict())
    assert torch.equal(other.observation(torch.arange(2)), teacher.observation(torch.arange(2)))


def test_bad_config_is_a_setting_error():
    with pytest.raises(SettingError, match="task_in_state"):
        TeacherConfig(task_in_state="nothing")
    cfg = TeacherConfig(history=2, ppo=dataclasses.replace(TeacherConfig.ppo, lr=1e-3))
    assert cfg.ppo.lr == 1e-3 and cfg.ppo.epochs == 10 and isinstance(cfg.ppo, PPOConfig)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_a_teacher_on_the_gpu_waits_for_it_only_to_read_its_update_s_scalars():
    """At an iteration boundary the teacher runs beside the agents' PPO updates on the same CUDA stream, so
    each device sync waits for their queued steps: recording, acting and storing transitions take host
    tensors without one, and an update syncs three times (its finiteness check, its scalars, the mean
    regret)."""
    from test_transfer import counting_syncs

    teacher = Teacher(D, 300, TeacherConfig(), device="cuda", seed=0)
    slots = torch.arange(300)
    teacher.record(slots, torch.randn(300, D), torch.randn(300))  # the first call's one-off copies
    with counting_syncs() as syncs:
        for _ in range(2):
            teacher.record(slots, torch.randn(300, D), torch.randn(300))
            acted = teacher.act(slots)
            teacher.add_transitions(acted, torch.randn(300), teacher.observation(slots))
    assert not syncs, syncs
    with counting_syncs() as syncs:
        logs = teacher.update()  # 600 transitions: 10 epochs of 2 minibatches of 256
    assert logs["teacher/transitions"] == 600.0
    assert len(syncs) == 3, syncs
