"""Where the shipped data files are: the repository's ``assets/`` folder, importable as ``barn_nav.assets``.

``assets/`` (at the repository root) holds the robot template ``jackal.xml``, the default
task set ``barn_default.npz`` and the default task VAEs ``vae_real.pt`` / ``vae_generated.pt``
that gcl trains on that set. ``pyproject.toml`` installs the folder as the package
``barn_nav.assets`` (``[tool.setuptools.package-dir]``), so :mod:`importlib.resources` finds it
the same way in an editable checkout and in an installed wheel. It belongs to barn_nav
because barn_nav needs its own files and never imports gcl; gcl reads its VAEs from here
too (through :mod:`gcl.resources`).

Only installs and checkouts whose files lie on disk are supported (pip's, editable or not);
the paths are handed to MuJoCo, numpy and torch as they are.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

#: the package the repository's ``assets/`` folder is installed as
ASSETS_PACKAGE = "barn_nav.assets"


def package_dir(package: str) -> Path:
    """The folder of an installed package's data files, on disk (e.g. ``"barn_nav.assets"``)."""
    root = resources.files(package)
    if not isinstance(root, Path):  # a zip import or a namespace spread over folders
        raise RuntimeError(f"{package}: its files are not one folder on disk ({root!r}); install gcl with pip")
    return root


def asset_path(name: str) -> Path:
    """The shipped asset ``name`` (a file name such as ``"jackal.xml"``) as a path on disk.

    The path is returned whether or not the file exists (the loader that opens it says when
    it does not), so that a missing asset never breaks an import.
    """
    if not name or Path(name).name != name:
        raise ValueError(f"{name!r}: an asset is named by its file name in assets/, without folders")
    return package_dir(ASSETS_PACKAGE) / name

