"""Actor and critic networks of a navigation agent (student or antagonist).

Both read the BARN observation keys and scale them by their known physical
bounds inside the network, so no running statistics exist to save, restore or
keep in sync between training and evaluation:

* ``lidar`` ``[*B, 720]`` ranges in metres -> clipped to ``[0, max_range]``,
  divided by ``max_range``, min-pooled by ``lidar_pool`` beams (the closest
  return of each group survives), then a small 1D conv stack;
* ``goal`` ``[*B, 2]`` (distance m, bearing rad, robot frame) ->
  ``(distance / goal_distance_scale, sin bearing, cos bearing)``;
* ``velocity`` ``[*B, 2]`` (v m/s, w rad/s) -> divided by the action bound
  ``max(|low|, |high|)`` per channel.

The actor is a :class:`~torchrl.modules.ProbabilisticActor` over a
:class:`~torchrl.modules.TanhNormal` bounded by the action spec, so sampled and
deterministic actions always lie inside ``[low, high]``. The critic is a
:class:`~torchrl.modules.ValueOperator` writing ``state_value`` ``[*B, 1]``.
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torch.nn import functional as F
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

from barn_nav.sim.config import SimConfig, check_fields, setting

#: observation keys the networks read, in argument order
OBS_KEYS: tuple[str, str, str] = ("lidar", "goal", "velocity")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Sizes and input scales of the actor and critic networks.

    Attributes:
        lidar_max_range: range (m) at which lidar readings saturate; ``SimConfig.max_range``.
        lidar_pool: beams per min-pooling group before the convolutions (720 / pool inputs).
        goal_distance_scale: metres that map to 1.0 in the goal-distance feature.
        conv_channels: output channels of each stride-2 conv layer over the pooled scan.
        conv_kernel: kernel size of every conv layer.
        hidden: widths of the MLP head after the encoder.
        init_log_std: initial policy log standard deviation (before the tanh squash).
    """

    lidar_max_range: float = setting(SimConfig.max_range, gt=0)
    lidar_pool: int = setting(4, ge=1)
    goal_distance_scale: float = setting(10.0, gt=0)
    conv_channels: tuple[int, ...] = setting((16, 32, 32), ge=1)
    conv_kernel: int = setting(5, ge=1)
    hidden: tuple[int, ...] = setting((256, 256), ge=1)
    init_log_std: float = -0.5

    def __post_init__(self):
        check_fields(self)


class NavEncoder(nn.Module):
    """Features of one navigation observation: ``(lidar, goal, velocity) -> [*B, out_features]``.

    Args:
        num_beams: lidar beams per scan (720 in BARN).
        velocity_scale: ``[2]`` divisor of ``(v, w)`` (the action bounds).
        cfg: network sizes and input scales.
    """

    def __init__(self, num_beams: int, velocity_scale: torch.Tensor, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("velocity_scale", torch.as_tensor(velocity_scale, dtype=torch.float32))
        layers: list[nn.Module] = []
        in_ch, length = 1, num_beams // cfg.lidar_pool
        pad = cfg.conv_kernel // 2
        for out_ch in cfg.conv_channels:
            layers += [nn.Conv1d(in_ch, out_ch, cfg.conv_kernel, stride=2, padding=pad), nn.ReLU()]
            in_ch, length = out_ch, (length + 2 * pad - cfg.conv_kernel) // 2 + 1
        self.conv = nn.Sequential(*layers, nn.Flatten())
        self.out_features = in_ch * length + 3 + 2

    def forward(self, lidar: torch.Tensor, goal: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
        batch = lidar.shape[:-1]
        scan = lidar.reshape(-1, 1, lidar.shape[-1]).clamp(0.0, self.cfg.lidar_max_range)
        scan = scan / self.cfg.lidar_max_range
        scan = -F.max_pool1d(-scan, self.cfg.lidar_pool)  # min-pool: keep the nearest return
        scan_features = self.conv(scan).reshape(*batch, -1)
        distance, bearing = goal[..., :1], goal[..., 1:2]
        goal_features = torch.cat(
            [distance / self.cfg.goal_distance_scale, torch.sin(bearing), torch.cos(bearing)], -1
        )
        return torch.cat([scan_features, goal_features, velocity / self.velocity_scale], -1)


class _ActorNet(nn.Module):
    """Encoder + MLP -> ``(loc [*B, A], scale [*B, A])`` of the pre-tanh Gaussian."""

    def __init__(self, encoder: NavEncoder, action_dim: int, cfg: ModelConfig):
        super().__init__()
        self.encoder = encoder
        self.head = MLP(
            in_features=encoder.out_features, out_features=2 * action_dim,
            num_cells=list(cfg.hidden), activation_class=nn.Tanh,
        )
        last = self.head[-1]
        nn.init.orthogonal_(last.weight, gain=0.01)
        nn.init.zeros_(last.bias)
        # biased_softplus_1.0 maps a zero output to scale 1.0; shift it to the configured init
        with torch.no_grad():
            target = torch.tensor(cfg.init_log_std).exp()
            last.bias[action_dim:] = torch.log(torch.expm1(target)) - torch.log(torch.expm1(torch.tensor(1.0)))
        self.split = NormalParamExtractor(scale_mapping="biased_softplus_1.0")

    def forward(self, lidar, goal, velocity):
        return self.split(self.head(self.encoder(lidar, goal, velocity)))


class _CriticNet(nn.Module):
    """Encoder + MLP -> ``state_value [*B, 1]``."""

    def __init__(self, encoder: NavEncoder, cfg: ModelConfig):
        super().__init__()
        self.encoder = encoder
        self.head = MLP(
            in_features=encoder.out_features, out_features=1,
            num_cells=list(cfg.hidden), activation_class=nn.Tanh,
        )

    def forward(self, lidar, goal, velocity):
        return self.head(self.encoder(lidar, goal, velocity))


def make_agent_modules(cfg, env_specs) -> tuple[ProbabilisticActor, ValueOperator]:
    """Build a fresh ``(actor, critic)`` pair for an environment.

    Args:
        cfg: a :class:`ModelConfig`, or a config node of its fields (a saved run's ``model``,
            built through :func:`gcl.config.build`).
        env_specs: the environment (anything with ``observation_spec`` and
            ``action_spec``, e.g. a TorchRL env). ``action_spec`` must be bounded
            (its ``low``/``high`` become the TanhNormal bounds and the velocity scale).

    Returns:
        ``actor`` writing ``loc``, ``scale``, ``action`` and ``action_log_prob``;
        ``critic`` writing ``state_value``, both on the env's device. The two share no
        parameters. The antagonist is built by a second call (independent initial weights).
    """
    if not isinstance(cfg, ModelConfig):
        from gcl.config import build

        cfg = build(ModelConfig, cfg, "model.")
    action_spec = env_specs.action_spec
    while len(action_spec.shape) > 1:  # drop the env batch dims: one per-env spec [A]
        action_spec = action_spec[0]
    low, high = action_spec.space.low, action_spec.space.high
    action_dim = int(low.shape[-1])
    velocity_scale = torch.maximum(low.abs(), high.abs()).to(torch.float32)
    num_beams = int(env_specs.observation_spec["lidar"].shape[-1])

    actor_net = _ActorNet(NavEncoder(num_beams, velocity_scale, cfg), action_dim, cfg)
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=list(OBS_KEYS), out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high},
        return_log_prob=True,
    )
    critic = ValueOperator(_CriticNet(NavEncoder(num_beams, velocity_scale, cfg), cfg), in_keys=list(OBS_KEYS))
    device = getattr(env_specs, "device", None) or low.device  # the networks live where the env's data does
    return actor.to(device), critic.to(device)
