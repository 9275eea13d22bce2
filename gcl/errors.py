"""User-facing errors: bad input gets one clear line and exit status 2."""

from __future__ import annotations

import argparse
import sys


class UserError(Exception):
    """An error caused by the user's input (bad file, bad override, missing checkpoint ...)."""


def guarded(fn, *args) -> int:
    """Call ``fn(*args)``; its exit status, or 2 after one line ``gcl: error: <message>`` on bad input:
    :class:`UserError`, a bad task or task file (:class:`barn_nav.maps.TaskError`), a bad setting
    (:class:`barn_nav.sim.config.SettingError`) and a device that is not there
    (:class:`barn_nav.sim.config.DeviceError`)."""
    from barn_nav.maps import TaskError
    from barn_nav.sim.config import DeviceError, SettingError

    try:
        rc = fn(*args)
    except (UserError, TaskError, SettingError, DeviceError) as exc:
        print(f"gcl: error: {exc}", file=sys.stderr)
        return 2
    return int(rc or 0)


def run_guarded(fn, argv) -> int:
    """Call ``fn(argv)`` (a command's ``main``) under :func:`guarded`."""
    return guarded(fn, argv)


class OneLineArgumentParser(argparse.ArgumentParser):
    """The ``gcl`` commands' argument parser: a usage error raises :class:`UserError` (one line
    ``gcl: error: <command>: <message>``, exit status 2 through :func:`run_guarded`) instead of
    argparse's usage dump."""

    def error(self, message):
        raise UserError(f"{self.prog.removeprefix('gcl ')}: {message}")
