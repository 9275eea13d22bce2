"""The shipped data files, installed as the package ``barn_nav.assets`` (see :mod:`barn_nav.resources`)."""
