"""``gcl vae``: train and evaluate the task VAE.

::

    gcl vae train [--config real|generated] [key=value ...] [Hydra's flags]
    gcl vae eval CHECKPOINT [--taskset FILE.npz] [--png OUT.png] [--num-prior N]

``train`` is a Hydra app (:func:`train_app`, primary config ``configs/vae.yaml``) whose root is
:class:`gcl.config.VAERunConfig`: ``--config NAME`` picks the recipe ``configs/vae/<NAME>.yaml``
(default ``real``; Hydra's ``vae@_global_=NAME``; a recipe of one's own goes in ``DIR/vae/NAME.yaml``
with Hydra's ``--config-dir DIR``), overrides are Hydra's (``train.epochs=100 out=/tmp/vae.pt``), and
``--cfg job`` prints the config. It fits the VAE on CPU, writes the checkpoint to ``out`` and prints
its quality (:func:`gcl.vae.evaluate_vae`). A bad override prints one line ``gcl: error: ...``
(status 2), as in ``gcl train``. ``eval`` prints the quality of a checkpoint on a task set's splits
(test: reconstruction, train: the reference distribution) and can draw prior samples and latent
interpolations to a PNG.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig

from gcl.config import VAERunConfig, build, run_app, to_dict
from gcl.errors import UserError, guarded
from gcl.resources import HYDRA_CONFIG_PATH


def _taskset(path):
    from barn_nav.maps import TaskSet

    if path:
        return TaskSet.load(path)
    from barn_nav.maps.dataset import default_taskset

    return default_taskset()


def training_grids(data) -> np.ndarray:
    """The VAE's training tasks ``[N, 30, 30]`` for a config's ``data`` (:class:`gcl.config.VAEDataConfig`)."""
    if data.source == "real":
        from gcl.vae import real_training_tasks

        holdout = {"val_fraction": data.val_fraction, "val_seed": data.val_seed}
        grids = real_training_tasks(_taskset(data.taskset), holdout).grids
    elif data.source == "generated":
        from barn_nav.maps.generator import generate_grids

        rng = np.random.default_rng(data.seed)
        grids = np.concatenate([generate_grids(rng, data.n_per_pair, p, s, inflation=data.inflation)
                                for p in data.fill_probs for s in data.smooth_iters])
    else:
        raise UserError(f"vae config: data.source must be real or generated, got {data.source!r}")
    if len(grids) == 0:
        raise UserError("vae config: no training tasks")
    return grids


def train(cfg: VAERunConfig) -> int:
    """Fit the task VAE of ``cfg``, write its checkpoint and print its quality."""
    from barn_nav.geometry import WALL_ROWS
    from gcl.vae import TaskDecoder, calibrate_threshold, evaluate_vae, train_vae

    if cfg.torch_threads is not None:
        torch.set_num_threads(cfg.torch_threads)
    grids = training_grids(cfg.data)
    print(f"training the task VAE on {len(grids)} {cfg.data.source} tasks for {cfg.train.epochs} epochs")
    start = time.perf_counter()
    vae, history = train_vae(grids, cfg.model, cfg.train, log_every=max(1, cfg.train.epochs // 10))
    seconds = time.perf_counter() - start
    if cfg.calibrate_threshold:
        density = float(np.asarray(grids)[:, WALL_ROWS[0] + 1 : WALL_ROWS[1]].mean())
        threshold = calibrate_threshold(vae, density, cfg.eval.num_prior, cfg.eval.seed)
        print(f"decode threshold {threshold:.3f} (prior density matched to the training tasks' {density:.3f})")
    out = Path(cfg.out)
    meta = {"config": to_dict(cfg), "train_seconds": round(seconds, 1),
            "final_loss": history[-1] if history else {}}
    vae.save(out, grids, meta)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) in {seconds:.0f} s")
    ts = _taskset(cfg.data.taskset)
    decoder = TaskDecoder(vae, grids, generator=torch.Generator().manual_seed(cfg.eval.seed))
    quality = evaluate_vae(decoder, ts.subset("test").grids, ts.subset("train").grids,
                           cfg.eval.num_prior, cfg.eval.seed)
    print(json.dumps(quality, indent=2))
    return 0


@hydra.main(version_base="1.3", config_path=HYDRA_CONFIG_PATH, config_name="vae")
def train_app(cfg: DictConfig) -> None:
    """``gcl vae train``'s job: :func:`train` on the checked config; bad input exits 2 after one line."""
    status = guarded(lambda: train(build(VAERunConfig, cfg)))
    if status:
        sys.exit(status)


def hydra_argv(argv: list[str]) -> list[str]:
    """``gcl vae train``'s arguments as Hydra's: ``--config NAME`` chooses the recipe
    ``configs/vae/NAME.yaml`` (Hydra's override ``vae@_global_=NAME``)."""
    argv = list(argv)
    if "--config" in argv:
        at = argv.index("--config")
        if at + 1 == len(argv) or argv[at + 1].startswith("-"):
            raise UserError("gcl vae train: --config takes a recipe name (configs/vae/NAME.yaml: real, generated)")
        argv[at : at + 2] = [f"vae@_global_={argv[at + 1]}"]
    return argv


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
    if argv[:1] == ["train"]:
        return run_app(train_app, "gcl vae train", hydra_argv(argv[1:]))
    parser = argparse.ArgumentParser(prog="gcl vae", description="train and evaluate the task VAE")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("train", help="train a task VAE and write its checkpoint (a Hydra app: gcl vae train --help)")
    ev = sub.add_parser("eval", help="print a checkpoint's quality, optionally draw samples")
    ev.add_argument("checkpoint")
    ev.add_argument("--taskset", default=None, help="task file (.npz); default: the default task set")
    ev.add_argument("--png", default=None, help="write prior samples and interpolations here")
    ev.add_argument("--num-prior", type=int, default=512)
    ev.add_argument("--seed", type=int, default=0)
    ev.set_defaults(run=_eval)
    args = parser.parse_args(argv)
    return args.run(args)
