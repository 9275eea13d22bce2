"""The Hydra configs, installed as the package ``gcl.configs`` (see :mod:`gcl.resources`).

The YAML files start from the structured configs of :mod:`gcl.config` (``gcl_train``, ``gcl_vae``);
importing this package, as Hydra does for ``pkg://gcl.configs``, stores them in Hydra's ConfigStore.
"""

from gcl.config import register

register()
