"""``python -m gcl ...`` is the same as the ``gcl`` console script."""

import sys

from gcl.cli import main

if __name__ == "__main__":  # not when a spawned worker process imports this module (gcl experiment --workers)
    sys.exit(main())
