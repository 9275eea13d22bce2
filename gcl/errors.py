"""User-facing errors: bad input gets one clear line and exit status 2."""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Mapping, Sequence
from typing import Any


class UserError(Exception):
    """An error caused by the user's input (bad file, bad override, missing checkpoint ...)."""


def settings_from_mapping(cls, cfg: Mapping[str, Any] | None, what: str) -> dict[str, Any]:
    """The keyword arguments of settings dataclass ``cls`` given in ``cfg`` (e.g. an OmegaConf node).

    Unknown keys raise :class:`UserError` naming ``what`` (``"ppo config"``); sequences (YAML lists)
    become tuples. ``None`` gives ``{}`` (all defaults).
    """
    cfg = dict(cfg or {})
    unknown = sorted(set(cfg) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise UserError(f"{what}: unknown keys {', '.join(unknown)}")
    return {k: tuple(v) if isinstance(v, Sequence) and not isinstance(v, str) else v for k, v in cfg.items()}


def run_guarded(fn, argv) -> int:
    """Call ``fn(argv)``; turn input errors into ``gcl: error: <message>`` and status 2."""
    from barn_nav.maps import TaskError

    try:
        rc = fn(argv)
    except (UserError, TaskError) as exc:
        print(f"gcl: error: {exc}", file=sys.stderr)
        return 2
    return int(rc or 0)
