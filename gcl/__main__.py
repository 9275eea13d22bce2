"""``python -m gcl ...`` is the same as the ``gcl`` console script."""

import sys

from gcl.cli import main

sys.exit(main())
