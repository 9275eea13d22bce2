"""``gcl maps``: build, import, export, show and summarise BARN task sets.

Every task FILE argument also accepts the literal word ``default`` (the shipped set)::

    gcl maps build [--out FILE] [--seed N] [--design per-pair|equal-draws]   (FILE: ./barn_default.npz)
    gcl maps show FILE --index I --out PNG
    gcl maps stats FILE [--json]
    gcl maps compare BARN300_NPZ [--tasks FILE] [--equal-draws]
    gcl maps import barn|rosmap|mesh FILES... --out FILE [--on-no-route skip|error|keep]
                    [--split train|test|FRACTION] [--seed N]
    gcl maps export FILE --index I --format rosmap|glb|obj|mjcf [--out PATH]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from gcl.errors import OneLineArgumentParser, UserError

STAT_FIELDS = ("obstacle_cells", "path_length")
#: where ``gcl maps build`` writes without ``--out`` (the working directory, never the shipped asset)
BUILD_OUT = "barn_default.npz"


def _load(source: str):
    from barn_nav.maps.dataset import resolve_taskset

    return resolve_taskset(source)


def _check_index(ts, index: int, source: str) -> None:
    if not 0 <= index < len(ts):
        raise UserError(f"{source}: index {index} out of range (the set has {len(ts)} tasks)")


def _cmd_build(args) -> int:
    from barn_nav.maps.dataset import build_default_taskset

    out = Path(args.out)
    ts = build_default_taskset(seed=args.seed, design=args.design.replace("-", "_"))
    ts.save(out)
    print(f"wrote {len(ts)} tasks ({int((ts.split == 0).sum())} train / {int((ts.split == 1).sum())} test) to {out}")
    return 0


def _cmd_show(args) -> int:
    from barn_nav.maps.render import save_task_png

    ts = _load(args.file)
    _check_index(ts, args.index, args.file)
    i = args.index
    length = float(ts.path_length[i])
    title = f"{ts.names[i]}  ({int(ts.grids[i].sum())} cells"
    title += f", path {length:.2f} m)" if np.isfinite(length) else ", no route)" if np.isinf(length) else ")"
    out = save_task_png(ts.grids[i], args.out, path=ts.path(i), title=title)
    print(f"wrote {out}")
    return 0


def _summary(values: np.ndarray) -> dict:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return {"count": 0}
    return {"count": int(len(v)), "mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()),
            "median": float(np.median(v)), "max": float(v.max())}


def taskset_stats(ts) -> dict:
    """Counts and the distribution of obstacle cells, path length and the 5 metrics.

    Returns ``{"overall": {...}, "groups": {"p=0.20 s=3": {...}, ...}}``; each entry holds
    ``count``, ``train``, ``test`` and per-field ``{count, mean, std, min, median, max}``.
    """
    from barn_nav.maps.taskset import METRIC_NAMES

    fields = {"obstacle_cells": ts.grids.sum(axis=(1, 2)), "path_length": ts.path_length}
    fields.update({name: ts.metrics[:, k] for k, name in enumerate(METRIC_NAMES)})

    def block(sel):
        out = {"count": int(sel.sum()), "train": int((ts.split[sel] == 0).sum()), "test": int((ts.split[sel] == 1).sum())}
        out.update({name: _summary(v[sel]) for name, v in fields.items()})
        return out

    groups = {}
    keys = sorted({(float(p), int(s)) for p, s in zip(ts.fill_prob, ts.smooth_iters) if np.isfinite(p)})
    for p, s in keys:
        groups[f"p={p:.2f} s={s}"] = block(np.isclose(ts.fill_prob, p) & (ts.smooth_iters == s))
    return {"overall": block(np.ones(len(ts), dtype=bool)), "groups": groups}


def _format_stats(stats: dict) -> str:
    lines = []
    for label, block in [("overall", stats["overall"])] + list(stats["groups"].items()):
        lines.append(f"{label}: {block['count']} tasks ({block['train']} train / {block['test']} test)")
        for name, s in block.items():
            if isinstance(s, dict):
                if s["count"] == 0:
                    lines.append(f"  {name:<26} n/a")
                else:
                    lines.append(f"  {name:<26} mean {s['mean']:8.3f}  std {s['std']:7.3f}  min {s['min']:8.3f}"
                                 f"  median {s['median']:8.3f}  max {s['max']:8.3f}")
    return "\n".join(lines)


def _cmd_stats(args) -> int:
    stats = taskset_stats(_load(args.file))
    print(json.dumps(stats, indent=2) if args.json else _format_stats(stats))
    return 0


def _cmd_compare(args) -> int:
    from barn_nav.maps.dataset import build_default_taskset, compare_with_real, format_table, load_barn300

    if not Path(args.barn300).is_file():
        raise UserError(f"{args.barn300}: no such file")
    real = load_barn300(args.barn300)
    rows = compare_with_real(_load(args.tasks), real, label=args.tasks)
    if args.equal_draws:
        rows += compare_with_real(build_default_taskset(design="equal_draws"), real, label="equal_draws")
    print(format_table(rows))
    return 0


def _cmd_import(args) -> int:
    from barn_nav.maps import importers

    fn = {"barn": importers.import_barn_worlds, "rosmap": importers.import_rosmaps,
          "mesh": importers.import_meshes}[args.kind]
    missing = [f for f in args.files if not Path(f).exists()]
    if missing:
        raise UserError(f"{missing[0]}: no such file")
    ts = fn(args.files, on_no_route=args.on_no_route)
    if args.split is not None:
        ts = ts.with_split(args.split, seed=args.seed)
    ts.save(args.out)
    n_train, n_test = int((ts.split == 0).sum()), int((ts.split == 1).sum())
    split = f" ({n_train} train / {n_test} test)" if args.split is not None else " (no split: evaluate it whole)"
    print(f"wrote {len(ts)} tasks{split} to {args.out}")
    return 0


def train_fraction(text: str) -> float:
    """``--split`` of ``gcl maps import``: ``train`` (1), ``test`` (0) or a train share in [0, 1]."""
    named = {"train": 1.0, "test": 0.0}
    if text in named:
        return named[text]
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected train, test or a train fraction in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"the train fraction must be in [0, 1], got {text}")
    return value


def _cmd_export(args) -> int:
    from barn_nav.maps import exporters

    ts = _load(args.file)
    _check_index(ts, args.index, args.file)
    suffix = {"rosmap": ".yaml", "glb": ".glb", "obj": ".obj", "mjcf": ".xml"}[args.format]
    out = Path(args.out) if args.out else Path(f"{ts.names[args.index]}{suffix}")
    exporters.export_task(ts, args.index, args.format, out)
    print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineArgumentParser(prog="gcl maps", description="build, import, export, show and summarise BARN task sets")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineArgumentParser)

    p = sub.add_parser("build", help="generate the default 300-task set (byte-stable per seed)")
    p.add_argument("--out", default=BUILD_OUT,
                   help=f"output .npz (default: {BUILD_OUT} in the working directory; the shipped set is "
                        f"never written unless named here)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--design", choices=["per-pair", "equal-draws"], default="per-pair",
                   help="per-pair: exactly 25 accepted maps per (p, s) pair, like the published BARN "
                        "set (default); equal-draws: the accepted maps of equally many draws per pair")
    p.set_defaults(fn=_cmd_build)

    p = sub.add_parser("show", help="draw one task to a PNG")
    p.add_argument("file", help="task file or 'default'")
    p.add_argument("--index", type=int, required=True)
    p.add_argument("--out", required=True, help="output .png")
    p.set_defaults(fn=_cmd_show)

    p = sub.add_parser("stats", help="counts and distributions per (p, s) pair and overall")
    p.add_argument("file", help="task file or 'default'")
    p.add_argument("--json", action="store_true")
    p.set_defaults(fn=_cmd_stats)

    p = sub.add_parser("compare", help="mean obstacle cells and path length against the real BARN worlds")
    p.add_argument("barn300", help="barn300.npz with the published worlds' cylinder positions")
    p.add_argument("--tasks", default="default", help="generated task file or 'default'")
    p.add_argument("--equal-draws", action="store_true",
                   help="also build the equal-draws design (accepted maps of equal draws per pair) and add its rows")
    p.set_defaults(fn=_cmd_compare)

    p = sub.add_parser("import", help="build a task set from BARN worlds, ROS maps or meshes")
    p.add_argument("kind", choices=["barn", "rosmap", "mesh"])
    p.add_argument("files", nargs="+")
    p.add_argument("--out", required=True)
    p.add_argument("--on-no-route", choices=["skip", "error", "keep"], default="skip")
    p.add_argument("--split", type=train_fraction, metavar="train|test|FRACTION",
                   help="give the set a split: all train, all test, or FRACTION of the maps (drawn with "
                        "--seed) in train and the rest in test, so it can be trained on with "
                        "env.taskset=FILE (default: no split; gcl eval --tasks evaluates it whole)")
    p.add_argument("--seed", type=int, default=0, help="seed of the --split FRACTION draw")
    p.set_defaults(fn=_cmd_import)

    p = sub.add_parser("export", help="write one task as a ROS map, mesh or MJCF scene")
    p.add_argument("file", help="task file or 'default'")
    p.add_argument("--index", type=int, required=True)
    p.add_argument("--format", required=True, choices=["rosmap", "glb", "obj", "mjcf"])
    p.add_argument("--out")
    p.set_defaults(fn=_cmd_export)
    return parser


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    return args.fn(args)
