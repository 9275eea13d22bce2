"""``gcl vae``: train and evaluate the task VAE.

::

    gcl vae train [--config real|generated|PATH.yaml] [key=value ...]
    gcl vae eval CHECKPOINT [--taskset FILE.npz] [--png OUT.png] [--num-prior N]

``train`` reads ``configs/vae/<config>.yaml`` (default ``real``), applies the
OmegaConf dot-list overrides (e.g. ``train.epochs=100 out=/tmp/vae.pt``), fits
the VAE on CPU and writes the checkpoint to ``out``, then prints its quality
(:func:`gcl.vae.evaluate_vae`). ``eval`` prints the quality of a checkpoint on a
task set's splits (test: reconstruction, train: the reference distribution)
and can draw prior samples and latent interpolations to a PNG.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from gcl.errors import UserError
from gcl.resources import config_path

CONFIG_DIR = config_path("vae")
#: env configs (``configs/env``): a real VAE holds out the validation maps of ``data.holdout_env``
ENV_CONFIG_DIR = config_path("env")


def load_config(name: str, overrides: list[str]):
    """``configs/vae/<name>.yaml`` (or a yaml path) merged with dot-list ``overrides``."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    path = Path(name) if name.endswith((".yaml", ".yml")) else CONFIG_DIR / f"{name}.yaml"
    if not path.is_file():
        raise UserError(f"{path}: no such VAE config")
    try:
        base = OmegaConf.load(path)
        OmegaConf.set_struct(base, True)
        return OmegaConf.merge(base, OmegaConf.from_dotlist(overrides))
    except OmegaConfBaseException as exc:
        raise UserError(f"{path}: bad override ({str(exc).splitlines()[0]})") from None
    except ValueError as exc:
        raise UserError(f"bad override {overrides}: {exc}") from None


def _taskset(path):
    from barn_nav.maps import TaskSet

    if path:
        return TaskSet.load(path)
    from barn_nav.maps.dataset import default_taskset

    return default_taskset()


def training_grids(data) -> np.ndarray:
    """The VAE's training tasks ``[N, 30, 30]`` for a config's ``data`` node."""
    if data.source == "real":
        from gcl.vae import real_training_tasks

        grids = real_training_tasks(_taskset(data.taskset), ENV_CONFIG_DIR / f"{data.holdout_env}.yaml").grids
    elif data.source == "generated":
        from barn_nav.maps.generator import generate_grids
        from barn_nav.maps.paths import ROUTE_INFLATION

        rng = np.random.default_rng(int(data.seed))
        inflation = int(data.get("inflation", ROUTE_INFLATION))
        grids = np.concatenate([generate_grids(rng, int(data.n_per_pair), float(p), int(s), inflation=inflation)
                                for p in data.fill_probs for s in data.smooth_iters])
    else:
        raise UserError(f"vae config: data.source must be real or generated, got {data.source!r}")
    if len(grids) == 0:
        raise UserError("vae config: no training tasks")
    return grids


def _train(args) -> int:
    from omegaconf import OmegaConf

    from barn_nav.geometry import WALL_ROWS
    from gcl.vae import (TaskDecoder, VAEConfig, VAETrainConfig, calibrate_threshold, evaluate_vae,
                         train_vae)

    cfg = load_config(args.config, args.overrides)
    if cfg.torch_threads is not None:
        torch.set_num_threads(int(cfg.torch_threads))
    model_cfg = VAEConfig(latent_dim=int(cfg.model.latent_dim), channels=tuple(cfg.model.channels))
    train_cfg = VAETrainConfig(**OmegaConf.to_container(cfg.train))
    grids = training_grids(cfg.data)
    print(f"training the task VAE on {len(grids)} {cfg.data.source} tasks for {train_cfg.epochs} epochs")
    start = time.perf_counter()
    vae, history = train_vae(grids, model_cfg, train_cfg, log_every=max(1, train_cfg.epochs // 10))
    seconds = time.perf_counter() - start
    if cfg.calibrate_threshold:
        density = float(np.asarray(grids)[:, WALL_ROWS[0] + 1 : WALL_ROWS[1]].mean())
        threshold = calibrate_threshold(vae, density, int(cfg.eval.num_prior), int(cfg.eval.seed))
        print(f"decode threshold {threshold:.3f} (prior density matched to the training tasks' {density:.3f})")
    out = Path(cfg.out)
    meta = {"config": OmegaConf.to_container(cfg), "train_seconds": round(seconds, 1),
            "final_loss": history[-1] if history else {}}
    vae.save(out, grids, meta)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) in {seconds:.0f} s")
    ts = _taskset(cfg.data.taskset)
    decoder = TaskDecoder(vae, grids, generator=torch.Generator().manual_seed(int(cfg.eval.seed)))
    quality = evaluate_vae(decoder, ts.subset("test").grids, ts.subset("train").grids,
                           int(cfg.eval.num_prior), int(cfg.eval.seed))
    print(json.dumps(quality, indent=2))
    return 0


def draw_samples(decoder, test_grids: np.ndarray, out: Path, num_samples: int = 16, steps: int = 8,
                 seed: int = 0) -> Path:
    """PNG: a row block of prior samples ``G(z)`` and, below, latent interpolations between test tasks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gen = torch.Generator().manual_seed(seed)
    prior, _ = decoder(torch.randn(num_samples, decoder.vae.latent_dim, generator=gen))
    pairs = torch.randperm(len(test_grids), generator=gen)[:4].view(2, 2)
    test = torch.from_numpy(np.asarray(test_grids, dtype=bool))
    rows = [prior[i : i + steps] for i in range(0, num_samples, steps)]
    for a, b in pairs.T:
        za, zb = decoder.vae.encode(test[[int(a), int(b)]]).cpu()
        w = torch.linspace(0, 1, steps)[:, None]
        rows.append(decoder((1 - w) * za + w * zb)[0])
    fig, axes = plt.subplots(len(rows), steps, figsize=(1.3 * steps, 1.45 * len(rows)))
    for r, row in enumerate(rows):
        for c in range(steps):
            ax = axes[r, c]
            ax.imshow(row[c].numpy().T, origin="lower", cmap="Greys", vmin=0, vmax=1)
            ax.set_xticks([])
            ax.set_yticks([])
        axes[r, 0].set_ylabel("prior" if r < len(rows) - 2 else "interp.", fontsize=8)
    fig.suptitle("G(z): prior samples z ~ N(0, I) (top), interpolations between held-out tasks (bottom)",
                 fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _eval(args) -> int:
    from gcl.vae import evaluate_vae, load_task_decoder

    decoder = load_task_decoder(args.checkpoint, seed=args.seed)
    ts = _taskset(args.taskset)
    quality = evaluate_vae(decoder, ts.subset("test").grids, ts.subset("train").grids, args.num_prior, args.seed)
    print(json.dumps(quality, indent=2))
    if args.png:
        print(f"wrote {draw_samples(decoder, ts.subset('test').grids, Path(args.png), seed=args.seed)}")
    return 0


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gcl vae", description="train and evaluate the task VAE")
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train a task VAE and write its checkpoint")
    train.add_argument("--config", default="real", help="configs/vae/<name>.yaml or a yaml path (default: real)")
    train.add_argument("overrides", nargs="*", help="key=value overrides (OmegaConf dot-list)")
    train.set_defaults(run=_train)
    ev = sub.add_parser("eval", help="print a checkpoint's quality, optionally draw samples")
    ev.add_argument("checkpoint")
    ev.add_argument("--taskset", default=None, help="task file (.npz); default: the default task set")
    ev.add_argument("--png", default=None, help="write prior samples and interpolations here")
    ev.add_argument("--num-prior", type=int, default=512)
    ev.add_argument("--seed", type=int, default=0)
    ev.set_defaults(run=_eval)
    args = parser.parse_args(argv)
    return args.run(args)
