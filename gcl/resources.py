"""Where gcl's shipped files are: the repository's ``configs/`` and ``assets/``, installed as packages.

``pyproject.toml`` installs the two top-level folders as packages
(``[tool.setuptools.package-dir]``), so :mod:`importlib.resources` finds them the same way in
an editable checkout and in an installed wheel:

* ``configs/`` is ``gcl.configs`` (:data:`CONFIG_PACKAGE`). Hydra reads it through
  ``config_path=HYDRA_CONFIG_PATH`` (``"pkg://gcl.configs"``); :func:`config_path` gives a
  config file or group folder on disk, e.g. ``config_path("vae", "real.yaml")``.
* ``assets/`` is ``barn_nav.assets`` (:mod:`barn_nav.resources`: barn_nav reads the robot and
  the default task set from it and never imports gcl); gcl's VAEs are there too
  (:func:`asset_path`).

A file path in a config (``method.vae.checkpoint``) goes through :func:`resolve_path`: the
user's file comes first (absolute, or relative to the working directory); else a relative
path that starts with ``assets/`` or ``configs/`` names the shipped file, so the default
``assets/vae_real.pt`` is found from any directory, installed or not.
"""

from __future__ import annotations

import os
from pathlib import Path

from barn_nav.resources import ASSETS_PACKAGE, asset_path, package_dir

__all__ = ["ASSETS_PACKAGE", "CONFIG_PACKAGE", "HYDRA_CONFIG_PATH", "SHIPPED_FOLDERS", "asset_path",
           "checkout_root", "config_path", "resolve_path"]

#: the package the repository's ``configs/`` folder is installed as
CONFIG_PACKAGE = "gcl.configs"
#: Hydra's name of that package (``@hydra.main(config_path=...)``, ``hydra.initialize(config_path=...)``)
HYDRA_CONFIG_PATH = f"pkg://{CONFIG_PACKAGE}"
#: the repository's top-level data folders and the packages they are installed as
SHIPPED_FOLDERS = {"configs": CONFIG_PACKAGE, "assets": ASSETS_PACKAGE}


def config_path(*parts: str) -> Path:
    """A file or folder of the shipped configs on disk; no parts: the config folder itself."""
    return package_dir(CONFIG_PACKAGE).joinpath(*parts)


def resolve_path(path: str | os.PathLike) -> Path:
    """A file named in a config: the user's file if there is one, else the shipped one.

    An absolute path (``~`` expanded), or a relative one that exists from the working
    directory, is returned as it is. A relative path ``assets/NAME`` or ``configs/...`` that
    does not exist there is the shipped file of that folder. Anything else is returned as
    given, for its loader to report as missing.
    """
    path = Path(path).expanduser()
    if path.is_absolute() or path.exists():
        return path
    folder, *rest = path.parts
    if folder in SHIPPED_FOLDERS and rest:
        shipped = package_dir(SHIPPED_FOLDERS[folder]).joinpath(*rest)
        if shipped.exists():
            return shipped
    return path


def checkout_root() -> Path | None:
    """The git checkout gcl is imported from (editable install, source tree), or ``None``.

    ``None`` when gcl is an installed wheel (its folder's parent is ``site-packages``) or a
    source tree without ``.git``: there is then no commit to record.
    """
    root = package_dir("gcl").parent
    if (root / ".git").exists() and (root / "pyproject.toml").is_file():
        return root
    return None
