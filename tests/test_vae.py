"""The task VAE: TensorDict modules, symmetry augmentation, the decoder G's validity, checkpoints, CLI."""

from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from barn_nav.maps.generator import generate_grids
from barn_nav.maps.paths import has_route
from gcl.cli import main as gcl_main
from gcl.errors import UserError
from gcl.vae import (TaskDecoder, TaskVAE, VAEConfig, VAETrainConfig, calibrate_threshold, evaluate_vae,
                     load_task_decoder, obstacle_iou, symmetry_augment, train_vae)

ROOT = Path(__file__).resolve().parents[1]
ASSETS = {"real": ROOT / "assets" / "vae_real.pt", "generated": ROOT / "assets" / "vae_generated.pt"}


@pytest.fixture(scope="module")
def grids():
    return generate_grids(np.random.default_rng(0), 48, 0.25, 3)


@pytest.fixture(scope="module")
def default_set():
    from barn_nav.maps.dataset import default_taskset

    return default_taskset()


def test_modules_write_the_documented_keys_and_shapes(grids):
    vae = TaskVAE(VAEConfig(latent_dim=16))
    td = vae(TensorDict({"task": torch.from_numpy(grids[:5])}, batch_size=[5]))
    assert td["loc"].shape == td["scale"].shape == td["z"].shape == (5, 16)
    assert td["logits"].shape == (5, 30, 30) and (td["scale"] > 0).all()
    losses = vae.loss(TensorDict({"task": torch.from_numpy(grids[:5])}, batch_size=[5]))
    assert set(losses.keys()) == {"loss", "loss_recon", "loss_kl"} and losses["loss_kl"] >= 0


def test_symmetry_augmentation_keeps_tasks_valid(default_set):
    real = torch.from_numpy(default_set.grids)
    assert has_route(real.numpy()).all()
    for flip in ((-2,), (-1,), (-2, -1)):  # r -> 29 - r, c -> 29 - c, both
        flipped = real.flip(flip)
        assert flipped[:, [0, 29]].all() and has_route(flipped.numpy()).all()
    out = symmetry_augment(real, torch.Generator().manual_seed(0))
    changed = (out != real).flatten(1).any(1).float().mean()
    assert 0.6 < changed < 0.9  # about 3 in 4 grids change (a symmetric grid may not)


def test_training_reduces_the_loss(grids):
    vae, history = train_vae(grids, VAEConfig(channels=(8, 16, 16)), VAETrainConfig(epochs=6, seed=0))
    assert history[-1]["loss"] < history[0]["loss"]
    assert not vae.training


def test_decoder_gives_valid_tasks_for_any_latent(grids):
    # an untrained VAE decodes mostly unroutable grids: every one must be repaired to a valid task
    torch.manual_seed(0)
    decoder = TaskDecoder(TaskVAE(VAEConfig(channels=(8, 16, 16))), grids, generator=torch.Generator().manual_seed(0))
    z = 3.0 * torch.randn(64, 32, generator=torch.Generator().manual_seed(1))
    tasks, info = decoder(z)
    assert tasks.shape == (64, 30, 30) and tasks.dtype == torch.bool
    assert tasks[:, [0, 29]].all() and has_route(tasks.numpy()).all()
    assert decoder.num_decoded == 64
    assert decoder.num_resampled + decoder.num_fallback == int((info["resampled"] | info["fallback"]).sum())
    assert not (info["resampled"] & info["fallback"]).any()
    fell_back = tasks[info["fallback"]]
    assert all((grids == t.numpy()).all((1, 2)).any() for t in fell_back)  # fallbacks are training tasks


@pytest.mark.parametrize("which", sorted(ASSETS))
def test_shipped_checkpoints_decode_valid_tasks(which):
    if not ASSETS[which].is_file():
        pytest.fail(f"{ASSETS[which]} is missing: run `gcl vae train --config {which}`")
    assert ASSETS[which].stat().st_size < 3e6
    decoder = load_task_decoder(ASSETS[which])
    tasks, info = decoder(torch.randn(256, 32, generator=torch.Generator().manual_seed(2)))
    assert tasks[:, [0, 29]].all() and has_route(tasks.numpy()).all()
    assert float(info["fallback"].float().mean()) < 0.1


def _grid_keys(grids: np.ndarray) -> set[bytes]:
    return {row.tobytes() for row in np.packbits(np.asarray(grids, bool).reshape(len(grids), -1), axis=1)}


@pytest.mark.parametrize("which", sorted(ASSETS))
def test_shipped_checkpoints_never_saw_a_validation_or_test_map(which, default_set):
    """The decoder's fallback pool is the checkpoint's training tasks: for GCL's VAE exactly the
    maps the trainer trains on (train split minus the validation maps of the default
    env.val_fraction / env.val_seed, gcl.config.EnvConfig), for CLUTR's generated ones; neither
    holds a validation or a test map."""
    from gcl.config import EnvConfig
    from gcl.env_factory import task_splits

    env = EnvConfig()
    splits = task_splits(default_set, env.val_fraction, env.val_seed)
    assert len(splits["val"]) > 0 and len(splits["test"]) > 0
    _, stored, _ = TaskVAE.load(ASSETS[which])
    stored = _grid_keys(stored)
    assert not stored & _grid_keys(splits["val"].grids)
    assert not stored & _grid_keys(splits["test"].grids)
    if which == "real":
        assert stored == _grid_keys(splits["train"].grids)


def test_real_training_tasks_follow_the_env_holdout(default_set, tmp_path):
    from gcl.vae import real_training_tasks

    tasks = real_training_tasks(default_set, {"val_fraction": 0.2, "val_seed": 3})
    assert len(tasks) == 210 - 42 and set(tasks.names) <= set(default_set.subset("train").names)
    with pytest.raises(UserError, match="no such env config"):
        real_training_tasks(default_set, tmp_path / "none.yaml")
    with pytest.raises(UserError, match="val_seed"):
        real_training_tasks(default_set, {"val_fraction": 0.1})


def test_real_checkpoint_quality(default_set):
    """Held-out reconstruction and prior statistics of the shipped GCL VAE (see docs/gcl.md)."""
    decoder = load_task_decoder(ASSETS["real"])
    q = evaluate_vae(decoder, default_set.subset("test").grids, default_set.subset("train").grids, 256, seed=0)
    assert q["recon_iou"] > 0.28
    assert abs(q["prior_density"] / q["reference_density"] - 1) < 0.1
    assert abs(q["prior_path_length"] / q["reference_path_length"] - 1) < 0.1


def test_calibrated_threshold_matches_the_target_density():
    torch.manual_seed(0)
    vae = TaskVAE(VAEConfig(channels=(8, 16, 16)))
    threshold = calibrate_threshold(vae, 0.15, num_samples=256, seed=0)
    assert float(vae.threshold) == pytest.approx(threshold)
    z = torch.randn(256, 32, generator=torch.Generator().manual_seed(0))
    assert float(vae.decode_raw(z)[:, 1:29].float().mean()) == pytest.approx(0.15, abs=0.005)


def test_obstacle_iou():
    a = torch.zeros(2, 30, 30, dtype=torch.bool)
    b = a.clone()
    a[:, [0, 29]] = b[:, [0, 29]] = True  # walls are ignored
    a[0, 5, 5:9] = True
    b[0, 5, 7:11] = True  # 2 shared of 6
    assert obstacle_iou(a, b).tolist() == [pytest.approx(2 / 6), 1.0]


def test_missing_and_corrupt_checkpoints_are_user_errors(tmp_path):
    with pytest.raises(UserError, match="no such VAE checkpoint"):
        TaskVAE.load(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="not a VAE checkpoint"):
        TaskVAE.load(bad)
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(UserError, match="expected format"):
        TaskVAE.load(tmp_path / "other.pt")
    assert gcl_main(["vae", "eval", str(bad)]) == 2


def test_cli_trains_a_checkpoint(tmp_path):
    """``gcl vae train`` as a user runs it, in a process of its own (a Hydra app run inside pytest's
    process has left the captured streams closed for the tests after it)."""
    import subprocess
    import sys

    def gcl(*args):
        return subprocess.run([sys.executable, "-m", "gcl", "vae", "train", *args], capture_output=True,
                              text=True, cwd=tmp_path, timeout=600)

    out = tmp_path / "vae.pt"
    done = gcl("--config", "generated", "data.n_per_pair=2", "data.fill_probs=[0.2]", "data.smooth_iters=[3]",
               "train.epochs=2", "model.channels=[8,16,16]", "eval.num_prior=16", f"out={out}")
    assert done.returncode == 0, done.stderr
    assert out.is_file()
    vae, train_grids, meta = TaskVAE.load(out)
    assert train_grids.shape == (2, 30, 30) and meta["config"]["train"]["epochs"] == 2
    assert '"recon_iou"' in done.stdout
    bad = gcl("train.nope=1")
    assert bad.returncode == 2
    assert bad.stderr.strip().startswith("gcl: error:") and len(bad.stderr.strip().splitlines()) == 1
