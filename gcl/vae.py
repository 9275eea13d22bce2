"""Task VAE: a latent space of 30 x 30 obstacle grids, and the decoder G that maps any latent to a valid task.

The VAE is built from TensorDict modules so its parts compose with TorchRL::

    encoder   task [B, 30, 30] bool        -> loc [B, D], scale [B, D]
    sample    loc, scale                   -> z [B, D]            (reparameterised)
    decoder   z [B, D]                     -> logits [B, 30, 30]  (occupancy log-odds)

``D = latent_dim`` (32 in the paper). :class:`TaskDecoder` is the paper's
``G: Z -> A^T``: it thresholds the decoder's occupancy (at the checkpoint's
``threshold``, calibrated after training, see :func:`calibrate_threshold`), forces the wall rows
``r = 0`` and ``r = 29``, and checks that the robot has a route from start to
goal (:func:`barn_nav.maps.paths.has_route`: the simulator's sense of a route, which its
route-distance reward needs; not BARN's stricter clearance rule
:func:`~barn_nav.maps.paths.has_inflated_route`, which the real training tasks pass and
which, enforced on decodes, would thin the prior's obstacles, see ``docs/gcl.md``). A decode with no route is
*repaired*: the latent is resampled around ``z`` (``z + repair_sigma * N(0, I)``,
up to ``repair_tries`` times, keeping the first decode with a route), and if
none has one the nearest (in latent space) of the VAE's own training tasks is
played instead. Both kinds of repair are counted.

Checkpoints are single ``torch.save`` files (see :meth:`TaskVAE.save`); a
missing or corrupt one raises :class:`gcl.errors.UserError`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

from barn_nav.geometry import GRID_SIZE, WALL_ROWS
from barn_nav.sim.config import SimConfig, check_fields, setting
from gcl.errors import UserError
from gcl.transfer import to_device

CHECKPOINT_FORMAT = "gcl.vae/1"


@dataclasses.dataclass(frozen=True)
class VAEConfig:
    """Architecture of the task VAE.

    Attributes:
        latent_dim: size D of the latent space.
        channels: conv channels of the three encoder stages (the decoder mirrors them).
        min_scale: floor of the posterior standard deviation.
    """

    latent_dim: int = setting(32, ge=1)
    channels: tuple[int, int, int] = setting((32, 64, 64), ge=1, length=3)
    min_scale: float = setting(1e-3, gt=0)

    def __post_init__(self):
        check_fields(self)


class _Encoder(nn.Module):
    """``task [B, 30, 30]`` -> ``loc, scale [B, D]``; three stride-2 convs 30 -> 15 -> 8 -> 4."""

    def __init__(self, cfg: VAEConfig):
        super().__init__()
        c1, c2, c3 = cfg.channels
        self.conv = nn.Sequential(
            nn.Conv2d(1, c1, 4, 2, 1), nn.ELU(),
            nn.Conv2d(c1, c2, 3, 2, 1), nn.ELU(),
            nn.Conv2d(c2, c3, 4, 2, 1), nn.ELU(),
            nn.Flatten(),
        )
        self.head = nn.Linear(c3 * 4 * 4, 2 * cfg.latent_dim)
        self.min_scale = cfg.min_scale

    def forward(self, task: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = task.to(torch.float32).unsqueeze(-3) * 2.0 - 1.0
        loc, pre_scale = self.head(self.conv(x)).chunk(2, dim=-1)
        return loc, nn.functional.softplus(pre_scale) + self.min_scale


class _Decoder(nn.Module):
    """``z [B, D]`` -> occupancy ``logits [B, 30, 30]``; transposed convs 4 -> 8 -> 15 -> 30."""

    def __init__(self, cfg: VAEConfig):
        super().__init__()
        c1, c2, c3 = cfg.channels
        self.c3 = c3
        self.head = nn.Sequential(nn.Linear(cfg.latent_dim, c3 * 4 * 4), nn.ELU())
        self.deconv = nn.Sequential(
            nn.ConvTranspose2d(c3, c2, 4, 2, 1), nn.ELU(),
            nn.ConvTranspose2d(c2, c1, 3, 2, 1), nn.ELU(),
            nn.ConvTranspose2d(c1, 1, 4, 2, 1),
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.head(z).unflatten(-1, (self.c3, 4, 4))
        return self.deconv(h).squeeze(-3)


class _Reparameterize(nn.Module):
    """``z = loc + scale * eps``, ``eps ~ N(0, I)``."""

    def forward(self, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        return loc + scale * torch.randn_like(loc)


class TaskVAE(nn.Module):
    """Convolutional VAE over task grids with TensorDict modules ``encoder``, ``sample``, ``decoder``.

    Calling it on a TensorDict with ``task [B, 30, 30]`` writes ``loc``, ``scale``,
    ``z`` and ``logits``. :meth:`loss` gives the negative ELBO terms.
    """

    def __init__(self, cfg: VAEConfig = VAEConfig()):
        super().__init__()
        self.cfg = cfg
        self.encoder = TensorDictModule(_Encoder(cfg), in_keys=["task"], out_keys=["loc", "scale"])
        self.sample = TensorDictModule(_Reparameterize(), in_keys=["loc", "scale"], out_keys=["z"])
        self.decoder = TensorDictModule(_Decoder(cfg), in_keys=["z"], out_keys=["logits"])
        self.model = TensorDictSequential(self.encoder, self.sample, self.decoder)
        #: occupancy probability above which a decoded cell is an obstacle
        self.register_buffer("threshold", torch.tensor(0.5))

    @property
    def latent_dim(self) -> int:
        return self.cfg.latent_dim

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        return self.model(td)

    def loss(self, td: TensorDictBase, beta: float = 1.0) -> TensorDict:
        """Negative ELBO of a batch: ``loss_recon`` (summed BCE per grid) + ``beta * loss_kl``.

        Wall rows are excluded from the reconstruction term (the decoder forces them).
        """
        td = self.model(td)
        interior = slice(WALL_ROWS[0] + 1, WALL_ROWS[1])
        target = td["task"].to(torch.float32)[..., interior, :]
        recon = nn.functional.binary_cross_entropy_with_logits(
            td["logits"][..., interior, :], target, reduction="none"
        ).sum((-1, -2)).mean()
        loc, scale = td["loc"], td["scale"]
        kl = 0.5 * (loc.pow(2) + scale.pow(2) - 1.0 - 2.0 * scale.log()).sum(-1).mean()
        return TensorDict(
            {"loss_recon": recon, "loss_kl": kl, "loss": recon + beta * kl}, batch_size=[]
        )

    @torch.no_grad()
    def encode(self, grids: torch.Tensor) -> torch.Tensor:
        """Posterior means ``loc [B, D]`` of ``grids [B, 30, 30]`` (bool)."""
        td = TensorDict({"task": to_device(grids, self.threshold.device)}, batch_size=grids.shape[:1])
        return self.encoder(td)["loc"]

    @torch.no_grad()
    def decode_raw(self, z: torch.Tensor) -> torch.Tensor:
        """Threshold the decoder for ``z [B, D]`` and force the walls: ``[B, 30, 30]`` bool (no route check)."""
        td = TensorDict({"z": to_device(z, self.threshold.device)}, batch_size=z.shape[:1])
        grids = torch.sigmoid(self.decoder(td)["logits"]) > self.threshold
        for row in WALL_ROWS:  # one row at a time: an index list would be copied to the device (a sync)
            grids[..., row, :] = True
        return grids

    # ------------------------------------------------------------ checkpoints
    def save(self, path: str | Path, train_grids: np.ndarray, meta: dict | None = None) -> Path:
        """Write a checkpoint with the weights, config and the training tasks (bit-packed).

        ``train_grids [N, 30, 30]`` are kept as the decoder's fallback for decodes
        that cannot be repaired by resampling (see :class:`TaskDecoder`).
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        grids = np.asarray(train_grids, dtype=bool)
        payload = {
            "format": CHECKPOINT_FORMAT,
            "config": dataclasses.asdict(self.cfg),
            "state_dict": {k: v.detach().cpu() for k, v in self.state_dict().items()},
            "train_grids": torch.from_numpy(np.packbits(grids.reshape(len(grids), -1), axis=1)),
            "meta": dict(meta or {}),
        }
        torch.save(payload, path)
        return path

    @classmethod
    def load(cls, path: str | Path, device=None) -> tuple["TaskVAE", np.ndarray, dict]:
        """Read a checkpoint: ``(vae, train_grids [N, 30, 30] bool, meta)``; bad files raise UserError."""
        path = Path(path)
        if not path.is_file():
            raise UserError(f"{path}: no such VAE checkpoint (train one with `gcl vae train`)")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # pickle / zip / EOF errors of a damaged file
            raise UserError(f"{path}: not a VAE checkpoint ({exc.__class__.__name__})") from None
        if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
            raise UserError(f"{path}: not a VAE checkpoint (expected format {CHECKPOINT_FORMAT})")
        try:
            cfg_dict = dict(payload["config"])
            cfg_dict["channels"] = tuple(cfg_dict["channels"])
            vae = cls(VAEConfig(**cfg_dict))
            vae.load_state_dict(payload["state_dict"])
            packed = payload["train_grids"].numpy()
            grids = np.unpackbits(packed, axis=1, count=GRID_SIZE * GRID_SIZE).astype(bool)
        except (KeyError, TypeError, RuntimeError, ValueError) as exc:
            raise UserError(f"{path}: damaged VAE checkpoint ({exc.__class__.__name__}: {exc})") from None
        return vae.to(device).eval(), grids.reshape(-1, GRID_SIZE, GRID_SIZE), dict(payload.get("meta", {}))


@dataclasses.dataclass(frozen=True)
class DecodeConfig:
    """How :class:`TaskDecoder` repairs invalid decodes.

    Attributes:
        repair_tries: resampling rounds around ``z`` before falling back.
        repair_sigma: standard deviation of the resampling noise (latent units).
        max_interior_cells: most occupied interior cells (rows 1..28) a valid task may have:
            the simulator's obstacle capacity (default: ``SimConfig.max_interior_obstacles``).
    """

    repair_tries: int = 8
    repair_sigma: float = 0.5
    max_interior_cells: int = SimConfig.max_interior_obstacles


class TaskDecoder:
    """The paper's G: any latent ``z [B, D]`` -> a valid task ``[B, 30, 30]`` bool.

    Valid means what the simulator needs: wall rows filled, a start-to-goal route for the robot
    (``has_route``, its C-space; the generator's acceptance adds BARN's 2-cell clearance, which
    G does not ask) and at most ``cfg.max_interior_cells`` occupied interior cells (what the
    simulator holds).
    :meth:`__call__` returns the grids and a TensorDict of per-row repair flags
    (``resampled``, ``fallback`` bool ``[B]``); the counters ``num_decoded``,
    ``num_resampled``, ``num_fallback`` accumulate over calls.

    Args:
        vae: the trained task VAE.
        fallback_grids: ``[N, 30, 30]`` bool tasks with a route (the VAE's training
            tasks, for GCL's VAE the trainer's training maps without the validation ones,
            :func:`real_training_tasks`); the nearest one to ``z`` (by posterior mean) is
            played when resampling fails.
        cfg: repair settings.
        generator: torch RNG for the resampling noise (seeded by the caller).
    """

    def __init__(self, vae: TaskVAE, fallback_grids: np.ndarray, cfg: DecodeConfig = DecodeConfig(),
                 generator: torch.Generator | None = None):
        from barn_nav.maps.paths import has_route

        self._has_route = has_route
        self.vae = vae
        self.cfg = cfg
        self.generator = generator
        fallback = np.asarray(fallback_grids, dtype=bool)
        keep = has_route(fallback)
        if not keep.any():
            raise UserError("VAE fallback tasks: none of them has a route from start to goal")
        self.fallback_grids = torch.from_numpy(fallback[keep])
        self.fallback_latents = vae.encode(self.fallback_grids).cpu()
        self.num_decoded = 0
        self.num_resampled = 0
        self.num_fallback = 0

    @property
    def device(self) -> torch.device:
        return self.vae.threshold.device

    def routable(self, grids: torch.Tensor) -> torch.Tensor:
        """Validity of torch grids ``[B, 30, 30]`` -> bool ``[B]`` (CPU): a route and few enough cells."""
        grids = grids.cpu()
        fits = grids[:, 1:-1].flatten(1).sum(1) <= self.cfg.max_interior_cells
        return torch.from_numpy(np.asarray(self._has_route(grids.numpy()))) & fits

    def __call__(self, z: torch.Tensor) -> tuple[torch.Tensor, TensorDict]:
        z = z.detach().to(torch.float32).cpu()
        b = z.shape[0]
        grids = self.vae.decode_raw(z).cpu()
        ok = self.routable(grids)
        resampled = torch.zeros(b, dtype=torch.bool)
        for _ in range(self.cfg.repair_tries):
            bad = (~ok).nonzero().squeeze(-1)
            if bad.numel() == 0:
                break
            noise = torch.randn(bad.numel(), z.shape[1], generator=self.generator)
            trial = self.vae.decode_raw(z[bad] + self.cfg.repair_sigma * noise).cpu()
            good = self.routable(trial)
            grids[bad[good]] = trial[good]
            ok[bad[good]] = True
            resampled[bad[good]] = True
        fallback = ~ok
        if fallback.any():
            nearest = torch.cdist(z[fallback], self.fallback_latents).argmin(-1)
            grids[fallback] = self.fallback_grids[nearest]
        self.num_decoded += b
        self.num_resampled += int(resampled.sum())
        self.num_fallback += int(fallback.sum())
        info = TensorDict({"resampled": resampled, "fallback": fallback}, batch_size=[b])
        return grids, info


def load_task_decoder(path: str | Path, device=None, cfg: DecodeConfig = DecodeConfig(),
                      seed: int = 0) -> TaskDecoder:
    """Load a VAE checkpoint and wrap it as a :class:`TaskDecoder` (fallback = its training tasks)."""
    vae, train_grids, _ = TaskVAE.load(path, device=device)
    return TaskDecoder(vae, train_grids, cfg, generator=torch.Generator().manual_seed(seed))


# ---------------------------------------------------------------- training
def real_training_tasks(taskset, env_config: str | Path | Mapping[str, Any]):
    """The real tasks GCL's VAE trains on: exactly the maps a training run trains on.

    That is the task set's train split minus the validation maps, as the trainer splits it
    (:func:`gcl.env_factory.task_splits` with the env config's ``val_fraction`` and ``val_seed``).
    The VAE never sees a validation or test map, so neither can its decoder's fallback pool
    (the training tasks stored in the checkpoint, see :class:`TaskDecoder`).

    Args:
        taskset: a :class:`barn_nav.maps.TaskSet` with a train split.
        env_config: the trainer's ``val_fraction`` / ``val_seed`` (a mapping, e.g. ``gcl vae train``'s
            ``data`` values, which default to :class:`gcl.config.EnvConfig`'s; or a yaml file of them).

    Returns:
        The training :class:`~barn_nav.maps.TaskSet` (its ``grids`` are ``[N, 30, 30]`` bool).
    """
    from gcl.env_factory import task_splits

    if not isinstance(env_config, Mapping):
        from omegaconf import OmegaConf

        path = Path(env_config)
        if not path.is_file():
            raise UserError(f"{path}: no such env config (the VAE's validation holdout is read from it)")
        env_config = OmegaConf.load(path)
    try:
        return task_splits(taskset, float(env_config["val_fraction"]), int(env_config["val_seed"]))["train"]
    except KeyError as exc:
        raise UserError(f"env config has no {exc} (the VAE's validation holdout)") from None


def symmetry_augment(grids: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Randomly mirror ``r -> 29 - r`` and flip ``c -> 29 - c`` (each with prob 1/2, per grid).

    Both keep a task valid. The mirror in ``r`` reflects the world about
    ``x = -2.25``, the line through the start and the goal, and swaps the two
    wall rows, so start, goal, walls and corridor map onto themselves. The flip in
    ``c`` reverses the field along the travel direction: the start and the goal
    both lie outside the field (below and above it) with open space across its
    full width between the walls, so a route through the flipped field is the
    original route run backwards, and ``has_route`` is unchanged.
    ``grids [B, 30, 30]`` -> same shape.
    """
    b = grids.shape[0]
    flip_r = torch.rand(b, generator=generator) < 0.5
    flip_c = torch.rand(b, generator=generator) < 0.5
    out = grids.clone()
    out[flip_r] = out[flip_r].flip(-2)
    out[flip_c] = out[flip_c].flip(-1)
    return out


@dataclasses.dataclass(frozen=True)
class VAETrainConfig:
    """Optimisation of the task VAE (see ``configs/vae/``).

    Attributes:
        epochs: passes over the training tasks.
        batch_size: grids per gradient step.
        lr: Adam learning rate.
        beta: weight of the KL term (1 = the ELBO).
        augment: apply :func:`symmetry_augment` to every batch.
        seed: seeds weights, batching and augmentation.
    """

    epochs: int = setting(250, ge=1)
    batch_size: int = setting(64, ge=1)
    lr: float = setting(1e-3, gt=0)
    beta: float = setting(1.0, ge=0)
    augment: bool = True
    seed: int = setting(0, ge=0)

    def __post_init__(self):
        check_fields(self)


def train_vae(grids: np.ndarray, model_cfg: VAEConfig = VAEConfig(),
              train_cfg: VAETrainConfig = VAETrainConfig(), log_every: int = 0) -> tuple[TaskVAE, list[dict]]:
    """Fit a :class:`TaskVAE` to ``grids [N, 30, 30]`` bool on CPU; returns ``(vae, history)``.

    ``history`` holds one dict of mean ``loss``, ``loss_recon``, ``loss_kl`` per epoch.
    """
    torch.manual_seed(train_cfg.seed)
    gen = torch.Generator().manual_seed(train_cfg.seed)
    data = torch.from_numpy(np.asarray(grids, dtype=bool))
    vae = TaskVAE(model_cfg)
    optim = torch.optim.Adam(vae.parameters(), lr=train_cfg.lr)
    history = []
    for epoch in range(train_cfg.epochs):
        order = torch.randperm(len(data), generator=gen)
        sums = {"loss": 0.0, "loss_recon": 0.0, "loss_kl": 0.0}
        for start in range(0, len(data), train_cfg.batch_size):
            batch = data[order[start : start + train_cfg.batch_size]]
            if train_cfg.augment:
                batch = symmetry_augment(batch, gen)
            losses = vae.loss(TensorDict({"task": batch}, batch_size=batch.shape[:1]), beta=train_cfg.beta)
            optim.zero_grad()
            losses["loss"].backward()
            optim.step()
            for key in sums:
                sums[key] += float(losses[key].detach()) * len(batch) / len(data)
        history.append(sums)
        if log_every and (epoch + 1) % log_every == 0:
            print(f"epoch {epoch + 1}: " + " ".join(f"{k}={v:.2f}" for k, v in sums.items()), flush=True)
    return vae.eval(), history


@torch.no_grad()
def calibrate_threshold(vae: TaskVAE, target_density: float, num_samples: int = 1024, seed: int = 0) -> float:
    """Set ``vae.threshold`` so decodes of prior samples have ``target_density`` obstacles off the walls.

    A VAE's decoded occupancy is blurred where the latent leaves a cell
    uncertain, so a fixed 0.5 threshold under-fills prior samples; the quantile
    of the prior's cell probabilities at ``1 - target_density`` restores the
    training tasks' mean density. Returns the new threshold.
    """
    gen = torch.Generator().manual_seed(seed)
    z = torch.randn(num_samples, vae.latent_dim, generator=gen).to(vae.threshold.device)
    td = TensorDict({"z": z}, batch_size=[num_samples])
    probs = torch.sigmoid(vae.decoder(td)["logits"])[..., WALL_ROWS[0] + 1 : WALL_ROWS[1], :]
    threshold = float(torch.quantile(probs.flatten().double(), 1.0 - float(target_density)))
    vae.threshold.fill_(threshold)
    return threshold


def obstacle_iou(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Intersection over union of the obstacle cells off the wall rows, per grid: ``[B]``."""
    interior = slice(WALL_ROWS[0] + 1, WALL_ROWS[1])
    p, t = pred[..., interior, :], target[..., interior, :]
    inter = (p & t).sum((-1, -2)).float()
    union = (p | t).sum((-1, -2)).float()
    return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(inter))


@torch.no_grad()
def reconstruction_iou(vae: TaskVAE, grids: np.ndarray) -> float:
    """Mean obstacle IoU (:func:`obstacle_iou`) of ``decode_raw(encode(x))`` over ``grids [N, 30, 30]``."""
    target = torch.from_numpy(np.asarray(grids, dtype=bool))
    return float(obstacle_iou(vae.decode_raw(vae.encode(target)).cpu(), target).mean())


@torch.no_grad()
def evaluate_vae(decoder: TaskDecoder, test_grids: np.ndarray, reference_grids: np.ndarray,
                 num_prior: int = 512, seed: int = 0) -> dict[str, float]:
    """Quality of a task VAE and its decoder G.

    * ``recon_iou``: :func:`reconstruction_iou` of ``test_grids`` (held-out tasks; ``G``-free
      reconstructions).
    * ``prior_*`` vs ``reference_*``: mean interior obstacle density and mean
      shortest path length (m) of ``G(z)``, ``z ~ N(0, I)`` (``num_prior`` draws),
      against ``reference_grids`` (the real tasks), and the repaired fractions.
    """
    from barn_nav.maps.paths import shortest_paths

    vae = decoder.vae
    gen = torch.Generator().manual_seed(seed)
    before = (decoder.num_resampled, decoder.num_fallback)
    prior, _ = decoder(torch.randn(num_prior, vae.latent_dim, generator=gen))
    reference = np.asarray(reference_grids, dtype=bool)
    interior = slice(WALL_ROWS[0] + 1, WALL_ROWS[1])
    prior_len = shortest_paths(prior.numpy())[0]
    ref_len = shortest_paths(reference)[0]
    return {
        "recon_iou": reconstruction_iou(vae, test_grids),
        "prior_density": float(prior[:, interior].float().mean()),
        "reference_density": float(reference[:, interior].mean()),
        "prior_path_length": float(prior_len[np.isfinite(prior_len)].mean()),
        "reference_path_length": float(ref_len[np.isfinite(ref_len)].mean()),
        "prior_resampled_fraction": (decoder.num_resampled - before[0]) / num_prior,
        "prior_fallback_fraction": (decoder.num_fallback - before[1]) / num_prior,
    }
