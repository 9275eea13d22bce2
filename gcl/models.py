"""Actor and critic networks of a navigation agent (student or antagonist), for S seeds at once.

Seeds as a batch dimension. Every layer holds the weights of ``S`` independent networks,
stacked along a leading seed dimension (``num_seeds``), and one call runs all of them: the
linear layers are batched matrix products (``torch.baddbmm``) and the convolutions grouped
convolutions with one group per seed (or, with ``conv_impl="windows"``, batched matrix products
of the scan's windows; with ``conv_impl="banded"``, batched products of tiles of the signal by
banded matrices), so ``S`` networks cost one kernel per layer instead of ``S``. Inputs follow one
layout convention,
*seed-major*: the leading batch dimension has ``S * k`` rows, rows ``[s * k, (s + 1) * k)``
belong to seed ``s`` (``[S * N]`` envs, ``[S * N, T]`` collected batches, ``[S, B]``
minibatches all qualify). With ``S = 1`` these are ordinary networks over any batch.
Seed ``s``'s initial weights are those of a one-seed network built under that seed's RNG
(:func:`make_agent_modules` takes one initialiser per seed), so a run of ``S`` seeds starts
each seed exactly where that seed alone would.

Both networks read the BARN observation keys and scale them by their known physical bounds
inside the network (no running statistics to save or keep in sync):

* ``lidar`` ``[*B, 720]`` ranges in metres -> clipped to ``[0, max_range]``, divided by
  ``max_range``, min-pooled by ``lidar_pool`` beams (the closest return of each group
  survives), then a stack of stride-2 convolutions;
* ``goal`` ``[*B, 2]`` (distance m, bearing rad, robot frame) ->
  ``(distance / goal_distance_scale, sin bearing, cos bearing)``;
* ``velocity`` ``[*B, 2]`` (v m/s, w rad/s) -> divided by the action bound
  ``max(|low|, |high|)`` per channel.

The actor is a :class:`~torchrl.modules.ProbabilisticActor` over a :class:`SquashedNormal`
bounded by the action spec, so sampled and deterministic actions lie inside ``[low, high]``.
The critic is a :class:`~torchrl.modules.ValueOperator` writing ``state_value`` ``[*B, 1]``.
Collection samples through :class:`SeededSampler`, which draws each seed's noise from that
seed's own generator.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import distributions as D
from torch import nn
from torch.nn import functional as F
from torchrl.modules import ProbabilisticActor, ValueOperator

from barn_nav.sim.config import SimConfig, check_fields, setting
from gcl.cuda_graphs import GraphedFunction

#: the implementations of the seed-stacked convolutions (``ModelConfig.conv_impl``)
CONV_IMPLS: tuple[str, ...] = ("grouped", "windows", "banded")

#: observation keys the networks read, in argument order
OBS_KEYS: tuple[str, str, str] = ("lidar", "goal", "velocity")

#: Gauss-Hermite nodes and weights of the entropy's expectation over the pre-squash Gaussian
_HERMITE = tuple(torch.as_tensor(a, dtype=torch.float32) for a in np.polynomial.hermite.hermgauss(16))
_HERMITE_ON: dict[tuple[torch.device, torch.dtype], tuple[torch.Tensor, torch.Tensor]] = {}


def _hermite(device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """The quadrature's ``(nodes, weights / sqrt(pi))`` on ``device``, copied there once (a host-to-device
    copy cannot be captured in a CUDA graph; the warm-up calls before a capture fill this cache)."""
    key = (device, dtype)
    if key not in _HERMITE_ON:
        nodes, weights = _HERMITE
        _HERMITE_ON[key] = (nodes.to(device, dtype), (weights / math.sqrt(math.pi)).to(device, dtype))
    return _HERMITE_ON[key]


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Sizes and input scales of the actor and critic networks.

    Attributes:
        lidar_max_range: range (m) at which lidar readings saturate; ``SimConfig.max_range``.
        lidar_pool: beams per min-pooling group before the convolutions (720 / pool inputs).
        goal_distance_scale: metres that map to 1.0 in the goal-distance feature.
        conv_channels: output channels of each stride-2 conv layer over the pooled scan.
        conv_kernel: kernel size of every conv layer.
        conv_impl: how the seed-stacked convs run: ``grouped`` (one grouped ``conv1d`` per layer,
            cuDNN / oneDNN; :class:`SeedConv1d`), ``windows`` (the scan's windows, ``Tensor.unfold``,
            and one batched matmul per layer; :class:`SeedWindowConv1d`) or ``banded`` (each layer's
            output in tiles of ``conv_tile`` positions, each tile's input window times one banded
            matrix, one batched matmul per layer; :class:`SeedBandedConv1d`). The same function of
            the same parameters (up to float rounding), so checkpoints load into any of them.
        conv_tile: ``banded`` only: output positions per tile (``None``: a layer's whole output, one
            banded matrix of the whole signal). Longer tiles make larger GEMMs and redundant
            arithmetic: about ``((tile - 1) * 2 + conv_kernel) / conv_kernel`` times the conv's.
        hidden: widths of the MLP head after the encoder.
        init_log_std: initial policy log standard deviation (before the tanh squash).
    """

    lidar_max_range: float = setting(SimConfig.max_range, gt=0)
    lidar_pool: int = setting(4, ge=1)
    goal_distance_scale: float = setting(10.0, gt=0)
    conv_channels: tuple[int, ...] = setting((16, 32, 32), ge=1)
    conv_kernel: int = setting(5, ge=1)
    conv_impl: str = setting("grouped", choices=CONV_IMPLS)
    conv_tile: int | None = setting(8, ge=1)
    hidden: tuple[int, ...] = setting((256, 256), ge=1)
    init_log_std: float = -0.5

    def __post_init__(self):
        check_fields(self)


# ----------------------------------------------------------------- seed layout
def seed_major(x: torch.Tensor, num_seeds: int, feature_dims: int = 1) -> torch.Tensor:
    """``[S * k, *rest, *F]`` (seed-major) -> ``[S, k * prod(rest), *F]`` (a view where possible)."""
    features = x.shape[x.ndim - feature_dims:]
    if x.shape[0] % num_seeds:
        raise ValueError(f"a batch of {x.shape[0]} rows is not seed-major over {num_seeds} seeds")
    return x.reshape(num_seeds, -1, *features)


class SeedLinear(nn.Module):
    """``S`` linear layers: ``[S, n, in] -> [S, n, out]`` in one batched matrix product.

    Args:
        layers: the ``S`` ``nn.Linear`` layers whose initial weights it takes.
        float32_output: under ``torch.autocast``, compute this layer in float32 anyway (a network's
            output layer: the action distribution's parameters and the value, from which PPO's
            probability ratio and value loss are formed, keep full precision).
    """

    def __init__(self, layers: Sequence[nn.Linear], float32_output: bool = False):
        super().__init__()
        self.float32_output = float32_output
        self.weight = nn.Parameter(torch.stack([layer.weight.detach().T for layer in layers]).contiguous())
        self.bias = nn.Parameter(torch.stack([layer.bias.detach() for layer in layers]).unsqueeze(1).contiguous())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.float32_output and torch.is_autocast_enabled(x.device.type):
            with torch.autocast(x.device.type, enabled=False):
                return self._product(x.float())
        return self._product(x)

    def _product(self, x: torch.Tensor) -> torch.Tensor:
        if self.weight.shape[-1] == 1:
            # one output (the critic's value): a row-wise dot product. A batched matrix-vector
            # product's summation order depends on the batch count on the CPU, and a seed must
            # compute the same value whichever seeds run beside it
            return (x * self.weight.transpose(1, 2)).sum(-1, keepdim=True) + self.bias
        return torch.baddbmm(self.bias, x, self.weight)


class SeedConv1d(nn.Module):
    """``S`` 1D convolutions as one grouped convolution: ``[n, S * C_in, L] -> [n, S * C_out, L_out]``.

    Seed ``s`` owns channels ``s * C : (s + 1) * C`` of the input and the output (``groups=S``),
    so one cuDNN / oneDNN call convolves every seed and no seed's output depends on another's.
    Parameters keep the seed as their leading dimension (``weight [S, C_out, C_in, k]``, ``bias
    [S, C_out]``), as every seed-stacked layer does (per-seed checkpoints slice it).

    Args:
        layers: the ``S`` ``nn.Conv1d`` layers (same shape, ``groups=1``, ``dilation=1``) whose
            initial weights, stride and padding it takes.
    """

    def __init__(self, layers: Sequence[nn.Conv1d]):
        super().__init__()
        first = layers[0]
        self.stride, self.padding = first.stride[0], first.padding[0]
        self.weight = nn.Parameter(torch.stack([layer.weight.detach() for layer in layers]).contiguous())
        self.bias = nn.Parameter(torch.stack([layer.bias.detach() for layer in layers]).contiguous())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.weight.shape[0]
        return F.conv1d(x, self.weight.flatten(0, 1), self.bias.flatten(), self.stride, self.padding, groups=s)

    def from_scan(self, scan: torch.Tensor) -> torch.Tensor:
        """The first layer's input from one-channel scans ``[S, n, L]``: ``[n, S (x 1 channel), L]``."""
        return scan.transpose(0, 1)

    def to_features(self, x: torch.Tensor) -> torch.Tensor:
        """The last layer's output ``[n, S * C, L]`` as ``[S, n, C * L]`` (per seed, as ``nn.Flatten`` orders it)."""
        return x.reshape(x.shape[0], self.weight.shape[0], -1).transpose(0, 1)


class SeedWindowConv1d(SeedConv1d):
    """:class:`SeedConv1d`'s convolutions, channels last, as one batched matmul of the scan's windows:
    ``[S, n, L, C_in] -> [S, n, L_out, C_out]``.

    The padded input's windows (``Tensor.unfold``, a view ``[S, n, L_out, C_in, k]``) are multiplied
    by each seed's ``weight [S, C_out, C_in, k]`` flattened to ``[S, C_out, C_in * k]`` in one
    ``torch.baddbmm``. The parameters, and so the checkpoints, are :class:`SeedConv1d`'s.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s, n = x.shape[:2]
        windows = F.pad(x, (0, 0, self.padding, self.padding)).unfold(2, self.weight.shape[-1], self.stride)
        out_length = windows.shape[2]
        y = torch.baddbmm(self.bias[:, None, :], windows.reshape(s, n * out_length, -1),
                          self.weight.flatten(2).transpose(1, 2))
        return y.reshape(s, n, out_length, -1)

    def from_scan(self, scan: torch.Tensor) -> torch.Tensor:
        """``[S, n, L]`` -> ``[S, n, L, 1 channel]``: channels last."""
        return scan.unsqueeze(-1)

    def to_features(self, x: torch.Tensor) -> torch.Tensor:
        """``[S, n, L, C]`` -> ``[S, n, C * L]`` (as ``nn.Flatten`` orders a conv's output)."""
        return x.transpose(-1, -2).flatten(2)


class SeedBandedConv1d(SeedConv1d):
    """:class:`SeedConv1d`'s convolutions as batched matmuls by banded matrices, on flat signals:
    ``[S, n, C_in * L_in] -> [S, n, C_out * L_out]`` (channel-major flattening, ``nn.Flatten``'s order).

    A stride-``s`` convolution is a linear map, and on ``T`` consecutive output positions it reads a
    window of ``W = (T - 1) * s + k`` input positions of every channel. Each layer cuts its output into
    ``G`` tiles of ``T`` positions (``tile``; the last tile may overhang the end and is cropped), takes
    the zero-padded input's ``G`` windows (``Tensor.unfold``) and multiplies each by one banded matrix
    ``[C_in * W, C_out * T]`` holding ``weight[o_c, i_c, t]`` at row ``i_c * W + j * s + t`` and column
    ``o_c * T + j``: one ``baddbmm`` of ``[S, n * G, C_in * W]`` rows per layer. The matrix is rebuilt
    from the weights at every call (its gradient summed back over its copies), so the parameters, and
    so the checkpoints, are :class:`SeedConv1d`'s. A tile costs about ``W / k`` times the convolution's
    multiply-adds: a long tile buys tensor-core-sized GEMMs (TF32, bfloat16) with redundant arithmetic,
    ``T = 1`` is :class:`SeedWindowConv1d`'s product. With one tile (``tile=None``) the zero padding is
    folded into the matrix, whose rows that would only meet it are dropped: the matrix is
    ``[C_in * L_in, C_out * L_out]`` and the layer one ``baddbmm`` of its flat input as it comes (no
    pad, no window, and so neither's copies nor their backward).

    Args:
        layers: the ``S`` ``nn.Conv1d`` layers, as :class:`SeedConv1d`.
        in_length: ``L_in``, the input signal's length (beams after pooling, or the previous layer's output).
        tile: output positions per tile (``None``: the whole output, one tile); the tiles are then
            evened out, ``T = ceil(L_out / ceil(L_out / tile))``.
    """

    def __init__(self, layers: Sequence[nn.Conv1d], in_length: int, tile: int | None = None):
        super().__init__(layers)
        _, c_out, c_in, k = self.weight.shape
        self.in_length = in_length
        self.out_length = (in_length + 2 * self.padding - k) // self.stride + 1
        self.tiles = 1 if tile is None else -(-self.out_length // max(1, min(tile, self.out_length)))
        self.tile = -(-self.out_length // self.tiles)
        self.window = (self.tile - 1) * self.stride + k
        padded = (self.tiles * self.tile - 1) * self.stride + k  # the last tile's window ends here
        self.pads = (self.padding, padded - in_length - self.padding)
        o_c, i_c, tap, j = torch.meshgrid(torch.arange(c_out), torch.arange(c_in), torch.arange(k),
                                          torch.arange(self.tile), indexing="ij")
        # one tile: the zero padding folded into the matrix (the rows that would only meet it dropped), so
        # the layer multiplies its flat input as it comes, without a pad or a window
        self.folded = self.tiles == 1
        length = in_length if self.folded else self.window
        at = j * self.stride + tap - (self.padding if self.folded else 0)  # the input position a copy meets
        inside = ((at >= 0) & (at < length)).reshape(-1, self.tile)
        self.rows, self.cols = c_in * length, c_out * self.tile
        positions = ((i_c * length + at) * self.cols + o_c * self.tile + j).reshape(-1, self.tile)
        copy_index = torch.arange(inside.numel()).reshape(inside.shape)
        # not in the state dict: functions of the layer's shape, rebuilt with it. Which of the weights'
        # copies land in the matrix (None: all of them; with the padding folded in, a copy that would
        # meet the padding does not) and where, each index once
        self.register_buffer("band_copies", None if inside.all() else copy_index[inside], persistent=False)
        self.register_buffer("band_targets", positions[inside], persistent=False)

    def matrix(self) -> torch.Tensor:
        """``[S, rows, C_out * T]``: each seed's banded matrix of one tile (``rows``: ``C_in * L_in``
        with one tile, whose padding is folded in, else ``C_in * W``).

        Each weight is copied ``T`` times (once per output position of the tile) and the copies that
        land are put in place. Every index of the two index ops is distinct, so their backward (a
        gather and a scatter-add of one value per entry) is deterministic, and a weight's gradient is
        the sum of its copies' (the expand's backward). No custom ``autograd.Function``: under
        ``torch.compile`` on CUDA (torch 2.11, inductor and ``aot_eager`` alike) one gave these weights
        zero gradients."""
        s = self.weight.shape[0]
        copies = self.weight.reshape(s, -1, 1).expand(-1, -1, self.tile).reshape(s, -1)  # [S, C_out * C_in * k * T]
        if self.band_copies is not None:
            copies = copies.index_select(1, self.band_copies)
        flat = self.weight.new_zeros(s, self.rows * self.cols).index_copy(1, self.band_targets, copies)
        return flat.reshape(s, self.rows, self.cols)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s, n = x.shape[:2]
        c_out, c_in = self.weight.shape[1:3]
        bias = self.bias[:, :, None].expand(s, c_out, self.tile).reshape(s, 1, self.cols)
        if self.folded:  # [S, n, C_in * L_in] @ [C_in * L_in, C_out * L_out]
            return torch.baddbmm(bias, x.reshape(s, n, self.rows), self.matrix())
        padded = F.pad(x.reshape(s, n, c_in, self.in_length), self.pads)
        windows = padded.unfold(-1, self.window, self.tile * self.stride)  # [S, n, C_in, G, W]
        rows = windows.transpose(2, 3).reshape(s, n * self.tiles, self.rows)
        y = torch.baddbmm(bias, rows, self.matrix())  # [S, n * G, C_out * T]
        y = y.reshape(s, n, self.tiles, c_out, self.tile).transpose(2, 3).reshape(s, n, c_out, -1)
        return y[..., : self.out_length].reshape(s, n, c_out * self.out_length)

    def from_scan(self, scan: torch.Tensor) -> torch.Tensor:
        """One-channel scans ``[S, n, L]`` are already flat."""
        return scan

    def to_features(self, x: torch.Tensor) -> torch.Tensor:
        """``[S, n, C * L]`` is already ``nn.Flatten``'s order."""
        return x


class SeedMLP(nn.Sequential):
    """``S`` MLPs with tanh between their :class:`SeedLinear` layers: ``[S, n, in] -> [S, n, out]``.

    The output layer computes in float32 even under ``torch.autocast`` (``float32_output``)."""

    def __init__(self, per_seed: Sequence[Sequence[nn.Linear]]):
        layers: list[nn.Module] = []
        stacks = list(zip(*per_seed))
        for depth, stacked in enumerate(stacks):
            if depth:
                layers.append(nn.Tanh())
            layers.append(SeedLinear(stacked, float32_output=depth == len(stacks) - 1))
        super().__init__(*layers)


# ------------------------------------------------------------------- networks
class NavEncoder(nn.Module):
    """Features of ``S`` seeds' observations: ``(lidar, goal, velocity) [S, n, .] -> [S, n, out_features]``.

    Args:
        convs: per seed, its ``nn.Conv1d`` layers (initial weights).
        velocity_scale: ``[2]`` divisor of ``(v, w)`` (the action bounds).
        cfg: network sizes and input scales.
    """

    def __init__(self, convs: Sequence[Sequence[nn.Conv1d]], velocity_scale: torch.Tensor, num_beams: int,
                 cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("velocity_scale", torch.as_tensor(velocity_scale, dtype=torch.float32))
        stacks = list(zip(*convs))
        if cfg.conv_impl == "banded":
            self.convs = nn.ModuleList(SeedBandedConv1d(stacked, length, cfg.conv_tile)
                                       for stacked, length in zip(stacks, conv_input_lengths(num_beams, cfg)))
        else:
            layer = SeedWindowConv1d if cfg.conv_impl == "windows" else SeedConv1d
            self.convs = nn.ModuleList(layer(stacked) for stacked in stacks)
        self.out_features = conv_output_size(num_beams, cfg) + 3 + 2

    def forward(self, lidar: torch.Tensor, goal: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
        s, n = lidar.shape[:2]
        scan = lidar.clamp(0.0, self.cfg.lidar_max_range) / self.cfg.lidar_max_range
        scan = -F.max_pool1d(-scan.reshape(s * n, 1, -1), self.cfg.lidar_pool)  # min-pool: keep the nearest return
        x = self.convs[0].from_scan(scan.reshape(s, n, -1))  # each conv implementation's own layout
        for conv in self.convs:
            x = torch.relu(conv(x))
        x = self.convs[-1].to_features(x)  # [S, n, C * L]
        distance, bearing = goal[..., :1], goal[..., 1:2]
        goal_features = torch.cat(
            [distance / self.cfg.goal_distance_scale, torch.sin(bearing), torch.cos(bearing)], -1
        )
        return torch.cat([x, goal_features, velocity / self.velocity_scale], -1)


def conv_input_lengths(num_beams: int, cfg: ModelConfig) -> list[int]:
    """The signal's length into each conv layer, and out of the last: ``len(conv_channels) + 1`` lengths."""
    lengths, pad = [num_beams // cfg.lidar_pool], cfg.conv_kernel // 2
    for _ in cfg.conv_channels:
        lengths.append((lengths[-1] + 2 * pad - cfg.conv_kernel) // 2 + 1)
    return lengths


def conv_output_size(num_beams: int, cfg: ModelConfig) -> int:
    """Features out of the conv stack: channels x length after the pooling and stride-2 layers."""
    return cfg.conv_channels[-1] * conv_input_lengths(num_beams, cfg)[-1]


class _SeedNet(nn.Module):
    """Encoder + MLP head over seed-major observations ``[S * k, *rest, .] -> [S * k, *rest, out]``."""

    def __init__(self, encoder: NavEncoder, head: SeedMLP, num_seeds: int):
        super().__init__()
        self.encoder, self.head, self.num_seeds = encoder, head, num_seeds

    def features(self, lidar, goal, velocity) -> torch.Tensor:
        s = self.num_seeds
        out = self.head(self.encoder(seed_major(lidar, s), seed_major(goal, s), seed_major(velocity, s)))
        return out.reshape(*lidar.shape[:-1], -1)


class _ActorNet(_SeedNet):
    """-> ``(loc [*B, A], scale [*B, A])`` of the pre-squash Gaussian."""

    def __init__(self, encoder, head, num_seeds):
        super().__init__(encoder, head, num_seeds)
        self.split = NormalParamExtractor(scale_mapping="biased_softplus_1.0")

    def forward(self, lidar, goal, velocity):
        return self.split(self.features(lidar, goal, velocity))


class _CriticNet(_SeedNet):
    """-> ``state_value [*B, 1]``."""

    def forward(self, lidar, goal, velocity):
        return self.features(lidar, goal, velocity)


def _seed_layers(cfg: ModelConfig, num_beams: int, out_features: int) -> tuple[list[nn.Conv1d], list[nn.Linear]]:
    """One seed's freshly initialised conv and linear layers (PyTorch's default init, global RNG)."""
    convs, in_ch = [], 1
    for out_ch in cfg.conv_channels:
        convs.append(nn.Conv1d(in_ch, out_ch, cfg.conv_kernel, stride=2, padding=cfg.conv_kernel // 2))
        in_ch = out_ch
    widths = [conv_output_size(num_beams, cfg) + 5, *cfg.hidden, out_features]
    return convs, [nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:])]


# --------------------------------------------------------------- distribution
class SquashedNormal(D.Distribution):
    """A diagonal Gaussian squashed into a box: ``a = mid + half * tanh(u)``, ``u ~ N(loc, scale)``.

    The distribution of TorchRL's ``TanhNormal`` with ``low``/``high`` bounds, written so that it
    reads nothing on the host: building it checks no values, and its entropy has no random draw.

    Args:
        loc, scale: ``[*B, A]`` parameters of the pre-squash Gaussian.
        low, high: ``[A]`` action bounds (``high > low``, checked once where the actor is built).

    ``log_prob`` inverts the squash with the pre-image clamped just inside ``(-1, 1)`` (as
    TorchRL's safe tanh does); ``entropy`` is the Gaussian's entropy plus the expected log-Jacobian
    of the squash, the expectation by 16-node Gauss-Hermite quadrature (deterministic, so a seed's
    loss never depends on another seed's draws).
    """

    arg_constraints: dict = {}
    has_rsample = True

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor, low: torch.Tensor, high: torch.Tensor):
        self.loc, self.scale = loc, scale
        self.mid, self.half = (high + low) / 2, (high - low) / 2
        super().__init__(batch_shape=loc.shape[:-1], event_shape=loc.shape[-1:], validate_args=False)

    def squash(self, u: torch.Tensor) -> torch.Tensor:
        return self.mid + self.half * torch.tanh(u)

    @staticmethod
    def _log_tanh_slope(u: torch.Tensor) -> torch.Tensor:
        """``log(1 - tanh(u)^2)``, stable for large ``|u|``."""
        return 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))

    def _log_abs_det(self, u: torch.Tensor) -> torch.Tensor:
        """``log |da/du|`` per dimension: ``log half + log(1 - tanh(u)^2)``."""
        return torch.log(self.half) + self._log_tanh_slope(u)

    def rsample_from(self, noise: torch.Tensor) -> torch.Tensor:
        """The action of standard normal ``noise`` ``[*B, A]`` (reparameterised)."""
        return self.squash(self.loc + self.scale * noise)

    def rsample(self, sample_shape=torch.Size()) -> torch.Tensor:
        shape = self._extended_shape(sample_shape)
        return self.rsample_from(torch.randn(shape, dtype=self.loc.dtype, device=self.loc.device))

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        unit = ((value - self.mid) / self.half).clamp(-1.0 + 1e-6, 1.0 - 1e-6)
        u = torch.atanh(unit)
        z = (u - self.loc) / self.scale
        normal = -0.5 * z.square() - torch.log(self.scale) - 0.5 * math.log(2 * math.pi)
        return (normal - self._log_abs_det(u)).sum(-1)

    def entropy(self) -> torch.Tensor:
        nodes, weights = _hermite(self.loc.device, self.loc.dtype)
        u = self.loc.unsqueeze(-1) + math.sqrt(2.0) * self.scale.unsqueeze(-1) * nodes  # [*B, A, Q]
        jacobian = torch.log(self.half) + (self._log_tanh_slope(u) * weights).sum(-1)
        gaussian = 0.5 * math.log(2 * math.pi * math.e) + torch.log(self.scale)
        return (gaussian + jacobian).sum(-1)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.squash(self.loc)

    @property
    def mode(self) -> torch.Tensor:
        return self.deterministic_sample


class SeededSampler(TensorDictModuleBase):
    """Sampled actions of a seed-major batch, each seed's noise from its own generator.

    Draws the noise, runs the actor's network (or ``params``, the same network compiled), builds
    its distribution and writes ``loc``, ``scale``, ``action`` and ``action_log_prob``, as the
    actor does under ``ExplorationType.RANDOM``; the noise of rows ``[s * k, (s + 1) * k)``
    comes from ``generators[s]``, so a seed's actions do not depend on which seeds run beside it.
    With ``cuda_graph`` the network and the sampling from the drawn noise replay as one CUDA graph
    on a CUDA device (:class:`~gcl.cuda_graphs.GraphedFunction`; the parameters are read where they
    are, so the PPO update's in-place steps reach it): the same kernels, one launch.

    Args:
        actor: the (seed-stacked) actor of :func:`make_agent_modules`.
        generators: one ``torch.Generator`` per seed, on the actor's device.
        params: the module writing ``loc`` and ``scale`` (default: the actor's own, ``actor.module[0]``).
        cuda_graph: replay the network and the sampling as one CUDA graph.
    """

    def __init__(self, actor: ProbabilisticActor, generators: Sequence[torch.Generator], params=None,
                 cuda_graph: bool = False):
        super().__init__()
        self.actor, self.generators = actor, list(generators)
        self.params = actor.module[0] if params is None else params
        self.in_keys = list(actor.in_keys)
        self.out_keys = ["loc", "scale", "action", "action_log_prob"]
        self.action_dim = int(actor.module[-1].distribution_kwargs["low"].shape[-1])
        self._act = GraphedFunction(self.act, enabled=cuda_graph)

    def noise(self, shape: torch.Size, device) -> torch.Tensor:
        """Standard normal ``shape`` (seed-major leading dim), seed ``s``'s block from ``generators[s]``."""
        per_seed = (shape[0] // len(self.generators), *shape[1:])
        return torch.cat([torch.randn(per_seed, generator=g, device=device) for g in self.generators])

    def act(self, noise: torch.Tensor, *observation: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(loc, scale, action, action_log_prob)`` of the observation (``in_keys`` order) and standard normal
        ``noise [*B, A]``."""
        out = self.params(TensorDict(dict(zip(self.in_keys, observation)), batch_size=noise.shape[:-1]))
        dist = self.actor.module[-1].get_dist(out)
        action = dist.rsample_from(noise)
        return out.get("loc"), out.get("scale"), action, dist.log_prob(action)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = [tensordict.get(key) for key in self.in_keys]
        noise = self.noise((*tensordict.batch_size, self.action_dim), observation[0].device)
        out = self._act(noise, *observation)
        if self._act.captured:  # copies: a replay's outputs are overwritten by the next one
            out = [x.clone() for x in out]
        return tensordict.update(dict(zip(self.out_keys, out)))


# -------------------------------------------------------------------- factory
def per_env_spec(action_spec):
    """The spec of one env's action ``[A]`` (the env batch dims dropped)."""
    while len(action_spec.shape) > 1:
        action_spec = action_spec[0]
    return action_spec


def action_bounds(env_specs) -> tuple[torch.Tensor, torch.Tensor]:
    """``(low [A], high [A])`` of a bounded action spec (its env batch dims dropped)."""
    action_spec = per_env_spec(env_specs.action_spec)
    low, high = action_spec.space.low, action_spec.space.high
    if not bool((high > low).all()):
        raise ValueError(f"the action spec needs high > low, got low {low.tolist()} and high {high.tolist()}")
    return low, high


def make_agent_modules(cfg, env_specs, initialisers: Sequence | None = None) -> tuple[ProbabilisticActor, ValueOperator]:
    """Build a fresh ``(actor, critic)`` pair, the networks of ``S`` seeds stacked.

    Args:
        cfg: a :class:`ModelConfig`, or a config node of its fields (a saved run's ``model``,
            built through :func:`gcl.config.build`).
        env_specs: the environment (anything with ``observation_spec`` and a bounded
            ``action_spec``, e.g. a TorchRL env): its ``low``/``high`` bound the actions and
            scale the velocity input.
        initialisers: one context manager factory per seed (``S = len(initialisers)``), under which
            that seed's initial weights are drawn (e.g. the seed's global RNG state, see
            :class:`gcl.seeding.SeedRNG`); ``None``: one seed, from the current global RNG.

    Returns:
        ``actor`` writing ``loc``, ``scale``, ``action`` and ``action_log_prob``; ``critic``
        writing ``state_value``, both on the env's device and over seed-major batches (see the
        module docstring). The two share no parameters; per seed, the actor's layers are drawn
        before the critic's.
    """
    import contextlib

    if not isinstance(cfg, ModelConfig):
        from gcl.config import build

        cfg = build(ModelConfig, cfg, "model.")
    initialisers = [contextlib.nullcontext] if initialisers is None else list(initialisers)
    device = getattr(env_specs, "device", None)  # the networks live where the env's data does
    low, high = action_bounds(env_specs)
    device = device or low.device
    low, high = low.to(device), high.to(device)
    action_dim = int(low.shape[-1])
    velocity_scale = torch.maximum(low.abs(), high.abs()).to(torch.float32)
    num_beams = int(env_specs.observation_spec["lidar"].shape[-1])

    actor_layers, critic_layers = [], []
    for initialiser in initialisers:
        with initialiser():
            convs, linears = _seed_layers(cfg, num_beams, 2 * action_dim)
            last = linears[-1]
            nn.init.orthogonal_(last.weight, gain=0.01)
            nn.init.zeros_(last.bias)
            # biased_softplus_1.0 maps a zero output to scale 1.0; shift it to the configured init
            with torch.no_grad():
                target = torch.tensor(cfg.init_log_std).exp()
                last.bias[action_dim:] = torch.log(torch.expm1(target)) - torch.log(torch.expm1(torch.tensor(1.0)))
            actor_layers.append((convs, linears))
            critic_layers.append(_seed_layers(cfg, num_beams, 1))
    num_seeds = len(initialisers)

    def net(cls, layers):
        encoder = NavEncoder([c for c, _ in layers], velocity_scale, num_beams, cfg)
        return cls(encoder, SeedMLP([lin for _, lin in layers]), num_seeds)

    actor = ProbabilisticActor(
        TensorDictModule(net(_ActorNet, actor_layers), in_keys=list(OBS_KEYS), out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=per_env_spec(env_specs.action_spec),
        distribution_class=SquashedNormal,
        distribution_kwargs={"low": low, "high": high},
        return_log_prob=True,
    )
    critic = ValueOperator(net(_CriticNet, critic_layers), in_keys=list(OBS_KEYS))
    return actor.to(device), critic.to(device)
