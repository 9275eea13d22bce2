"""The Hydra configs, installed as the package ``gcl.configs`` (see :mod:`gcl.resources`)."""
