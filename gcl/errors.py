"""User-facing errors: bad input gets one clear line and exit status 2."""

from __future__ import annotations

import sys


class UserError(Exception):
    """An error caused by the user's input (bad file, bad override, missing checkpoint ...)."""


def run_guarded(fn, argv) -> int:
    """Call ``fn(argv)``; turn input errors into ``gcl: error: <message>`` and status 2."""
    from barn_nav.maps import TaskError

    try:
        rc = fn(argv)
    except (UserError, TaskError) as exc:
        print(f"gcl: error: {exc}", file=sys.stderr)
        return 2
    return int(rc or 0)
