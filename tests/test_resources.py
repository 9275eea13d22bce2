"""The shipped configs and assets are found as packages (gcl.resources, barn_nav.resources), never through the source tree."""

from __future__ import annotations

import glob
import json
import re
import shutil
from pathlib import Path

import pytest

from barn_nav.resources import asset_path
from gcl import __version__
from gcl.resources import HYDRA_CONFIG_PATH, checkout_root, config_path, resolve_path
from gcl.runs import RunDir, write_meta

ROOT = Path(__file__).resolve().parents[1]
#: every file of the repository's assets/ folder
ASSETS = ("jackal.xml", "barn_default.npz", "vae_real.pt", "vae_generated.pt")
PACKAGE_SOURCES = (ROOT / "gcl", ROOT / "envs" / "barn_nav")


def test_every_shipped_file_is_found_in_this_checkout():
    for name in ASSETS:
        assert asset_path(name).is_file(), name
        assert asset_path(name).samefile(ROOT / "assets" / name), name
    assert config_path("config.yaml").samefile(ROOT / "configs" / "config.yaml")
    assert config_path("vae", "real.yaml").is_file()
    assert config_path().samefile(ROOT / "configs")


def test_asset_names_are_file_names():
    with pytest.raises(ValueError, match="file name"):
        asset_path("../configs/config.yaml")


def test_no_package_module_finds_files_from_its_own_location():
    offenders = [f"{path.relative_to(ROOT)}:{n}" for src in PACKAGE_SOURCES for path in sorted(src.rglob("*.py"))
                 for n, line in enumerate(path.read_text().splitlines(), 1) if "__file__" in line]
    assert not offenders, f"use gcl.resources / barn_nav.resources, not __file__: {offenders}"


def _pyproject() -> dict:
    tomllib = pytest.importorskip("tomllib")
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_the_wheel_ships_every_package_and_every_data_file():
    setup = _pyproject()
    package_dir = setup["package-dir"]
    source_packages = {"gcl.configs", "barn_nav.assets"}
    for name in ("gcl", "barn_nav"):
        top = ROOT / package_dir[name]
        source_packages |= {".".join((name, *init.parent.relative_to(top).parts)) for init in top.rglob("__init__.py")}
    assert set(setup["packages"]) == source_packages
    for package, patterns in setup["package-data"].items():
        folder = ROOT / package_dir[package]
        shipped = {f for pattern in patterns for f in glob.glob(pattern, root_dir=folder, recursive=True)}
        present = {str(p.relative_to(folder)) for p in folder.rglob("*")
                   if p.is_file() and p.suffix not in (".py", ".pyc")}
        assert shipped == present, package


def test_resolve_path_prefers_the_users_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shipped = resolve_path("assets/vae_real.pt")
    assert shipped.samefile(asset_path("vae_real.pt"))
    assert resolve_path("configs/method/gcl.yaml").samefile(config_path("method", "gcl.yaml"))
    assert resolve_path("assets/missing.pt") == Path("assets/missing.pt")  # its loader reports it
    assert resolve_path(tmp_path / "mine.pt") == tmp_path / "mine.pt"
    (tmp_path / "assets").mkdir()
    (tmp_path / "assets" / "vae_real.pt").write_bytes(b"")
    assert resolve_path("assets/vae_real.pt") == Path("assets/vae_real.pt")


def test_hydra_reads_the_config_package():
    from hydra import compose, initialize

    with initialize(version_base="1.3", config_path=HYDRA_CONFIG_PATH):
        cfg = compose(config_name="vae/real")
    assert cfg.vae.data.source == "real"


def test_run_meta_records_git_only_from_a_checkout(tmp_path):
    root = checkout_root()
    if (ROOT / ".git").exists():
        assert root == ROOT
    write_meta(RunDir(tmp_path / "checkout"), root)
    write_meta(RunDir(tmp_path / "installed"), None)
    checkout = json.loads((tmp_path / "checkout" / "meta.json").read_text())
    installed = json.loads((tmp_path / "installed" / "meta.json").read_text())
    assert checkout["gcl"] == installed["gcl"] == __version__
    if root is not None and shutil.which("git"):
        assert re.fullmatch(r"[0-9a-f]{40}", checkout["git"]["commit"])
    assert installed["git"] == {"commit": None, "dirty": None}
