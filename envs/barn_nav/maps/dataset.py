"""The default 300-task set, its train/test split, and the comparison with the real BARN worlds.

``default_taskset()`` loads ``assets/barn_default.npz``, which
``build_default_taskset(seed=0)`` reproduces byte for byte (``gcl maps build``).

Comparison with the published worlds (obstacle cells, path length and BARN's five difficulty
metrics; the table in ``docs/maps.md``)::

    gcl maps compare /path/to/barn300.npz [--tasks FILE] [--equal-draws]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from barn_nav.geometry import CELL, FIELD_X0, FIELD_Y0, GRID_SIZE
from barn_nav.maps.generator import generate_taskset, hollow, parameter_pairs
from barn_nav.maps.paths import shortest_paths
from barn_nav.maps.taskset import METRIC_NAMES, SPLITS, TaskError, TaskSet
from barn_nav.resources import asset_path

#: fraction of each parameter pair's maps that goes to the train split
TRAIN_FRACTION: float = 0.7
DEFAULT_SEED: int = 0
DEFAULT_DESIGN: str = "per_pair"
#: maps in the default set (12 pairs x 25 maps)
DEFAULT_SIZE: int = 300
#: tolerance of the half-up rounding of train shares (0.7 * 25 must round like 17.5)
_ROUND_EPS: float = 1e-9
#: the shipped default set (repository ``assets/``)
DEFAULT_TASKSET_PATH: Path = asset_path("barn_default.npz")


def train_counts(sizes: np.ndarray, rng: np.random.Generator, train_fraction: float = TRAIN_FRACTION) -> np.ndarray:
    """Train maps per group: ``round(train_fraction * size)``, corrected to an exact total.

    Each group first gets its share rounded half up. If those add up to more (fewer) than
    ``round(train_fraction * sizes.sum())``, the difference is taken from (given to) the groups
    whose share was rounded up (down) the most, one map each; ties are broken by ``rng``. Every
    group thus ends with ``floor`` or ``ceil`` of its share.
    """
    share = sizes * train_fraction
    counts = np.floor(share + 0.5 + _ROUND_EPS).astype(int)
    excess = int(counts.sum()) - int(np.floor(train_fraction * sizes.sum() + 0.5 + _ROUND_EPS))
    residual = (counts - share) * np.sign(excess)  # > 0: rounded in the direction to undo
    order = rng.permutation(len(sizes))
    order = order[np.argsort(-residual[order], kind="stable")][: abs(excess)]
    counts[order] -= np.sign(excess)
    return counts


def assign_split(ts: TaskSet, seed: int, train_fraction: float = TRAIN_FRACTION) -> TaskSet:
    """Train/test split stratified by ``(fill_prob, smooth_iters)`` pair, in place and returned.

    Per pair :func:`train_counts` maps go to train (total ``round(train_fraction * N)``); which
    maps, and which pairs absorb the rounding correction, is drawn from ``seed``.
    """
    keys = np.stack([ts.fill_prob.astype(np.float64), ts.smooth_iters.astype(np.float64)], axis=1)
    pairs, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    n_train = train_counts(np.bincount(inverse, minlength=len(pairs)), rng, train_fraction)
    split = np.full(len(ts), SPLITS["test"], np.int8)
    for k in range(len(pairs)):
        members = np.flatnonzero(inverse == k)
        split[rng.choice(members, size=n_train[k], replace=False)] = SPLITS["train"]
    ts.split = split
    return ts


def build_default_taskset(seed: int = DEFAULT_SEED, design: str = DEFAULT_DESIGN) -> TaskSet:
    """The 300-map BARN design set with paths, metrics and a stratified 210/90 split.

    ``design="per_pair"`` (the shipped set: 25 per pair) or ``"equal_draws"``, as in
    :func:`barn_nav.maps.generator.generate_taskset`.
    """
    if design == "per_pair":
        ts = generate_taskset(seed=seed, design=design, n_per_pair=DEFAULT_SIZE // len(parameter_pairs()))
    else:
        ts = generate_taskset(seed=seed, design=design, n_maps=DEFAULT_SIZE)
    ts.attrs["train_fraction"] = TRAIN_FRACTION
    return assign_split(ts, seed)


def default_taskset() -> TaskSet:
    """The shipped default set (``assets/barn_default.npz``, built by ``build_default_taskset(0)``)."""
    return TaskSet.load(DEFAULT_TASKSET_PATH)


def resolve_taskset(source: str) -> TaskSet:
    """A task set from a file path, or the shipped set for the literal word ``default``."""
    return default_taskset() if source == "default" else TaskSet.load(source)


# ------------------------------------------------------------------ real worlds
def load_barn300(path: str | Path) -> np.ndarray:
    """Field grids ``[300, 30, 30]`` of the published worlds in ``barn300.npz``.

    Field cylinders are those with ``y > 5.1`` m; cell ``r = round((x - FIELD_X0) / 0.15)``,
    ``c = round((y - FIELD_Y0) / 0.15)``.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = sorted((k for k in z.files if k.startswith("cylinders_")), key=lambda k: int(k.split("_")[1]))
            cylinders = [z[k] for k in keys]
    except Exception as exc:
        raise TaskError(f"{path}: not a BARN cylinder file ({exc.__class__.__name__}: {exc})") from None
    if not cylinders:
        raise TaskError(f"{path}: no cylinders_<i> arrays")
    grids = np.zeros((len(cylinders), GRID_SIZE, GRID_SIZE), dtype=bool)
    for i, cyl in enumerate(cylinders):
        field = cyl[cyl[:, 1] > FIELD_Y0 - CELL / 2]
        r = np.rint((field[:, 0] - FIELD_X0) / CELL).astype(int)
        c = np.rint((field[:, 1] - FIELD_Y0) / CELL).astype(int)
        if r.min() < 0 or r.max() >= GRID_SIZE or c.min() < 0 or c.max() >= GRID_SIZE:
            raise TaskError(f"{path}: world {i} has field cylinders off the 30 x 30 lattice")
        grids[i, r, c] = True
    return grids


#: quantities of the generated-vs-real table: (row key, heading)
COMPARED: tuple[tuple[str, str], ...] = (
    ("cells", "obstacle cells"),
    ("length", "shortest path (m)"),
    ("distance_closest_obstacle", "distance to closest obstacle (m)"),
    ("average_visibility", "average visibility (m)"),
    ("dispersion", "dispersion (switches)"),
    ("characteristic_dimension", "characteristic dimension (m)"),
    ("tortuosity", "tortuosity"),
)


def _quantities(grids: np.ndarray, lengths: np.ndarray, metrics: np.ndarray) -> dict[str, np.ndarray]:
    """Per-map values of :data:`COMPARED`: hollowed obstacle cells, path length, the five metrics."""
    out = {"cells": hollow(grids).sum(axis=(1, 2)).astype(np.float64), "length": lengths.astype(np.float64)}
    out.update({name: metrics[:, k].astype(np.float64) for k, name in enumerate(METRIC_NAMES)})
    return out


def compare_with_real(generated: TaskSet, real_grids: np.ndarray, label: str = "all") -> list[dict]:
    """Rows of the generated-vs-real table: means of every :data:`COMPARED` quantity.

    Rows: the whole generated set (named ``label``), then one row per ``(p, s)`` pair of it (the
    real worlds carry no parameters, so their ``real_*`` values are NaN). Each row holds ``group``,
    ``n`` and ``gen_<key>`` / ``real_<key>`` for the keys of :data:`COMPARED`. Obstacle cells are
    counted after :func:`~barn_nav.maps.generator.hollow` (the published worlds hold no enclosed
    cylinders; it leaves them unchanged); path lengths of both sets come from
    :func:`barn_nav.maps.paths.shortest_paths` and the metrics from
    :func:`barn_nav.maps.metrics.batch_difficulty_metrics` along those paths.
    """
    from barn_nav.maps.metrics import batch_difficulty_metrics

    real_len, real_paths = shortest_paths(real_grids)
    real = _quantities(real_grids, real_len, batch_difficulty_metrics(real_grids, real_paths))
    gen_len, gen_metrics = generated.path_length.astype(np.float64), generated.metrics.astype(np.float64)
    if np.isnan(gen_len).any() or np.isnan(gen_metrics).any():
        gen_len, gen_paths = shortest_paths(generated.grids)
        gen_metrics = batch_difficulty_metrics(generated.grids, gen_paths)
    gen = _quantities(generated.grids, gen_len, gen_metrics)

    def row(group: str, sel: np.ndarray, with_real: bool) -> dict:
        out = {"group": group, "n": int(sel.sum())}
        for key, _ in COMPARED:
            out[f"gen_{key}"] = float(gen[key][sel].mean())
            out[f"real_{key}"] = float(real[key].mean()) if with_real else np.nan
        return out

    rows = [row(label, np.ones(len(generated), bool), True)]
    for p, s in parameter_pairs():
        sel = np.isclose(generated.fill_prob, p) & (generated.smooth_iters == s)
        if sel.any():
            rows.append(row(f"{label}: p={p:.2f} s={s}", sel, False))
    return rows


def format_table(rows: list[dict]) -> str:
    """Markdown of :func:`compare_with_real` rows: one generated-vs-real table per whole set (one
    line per quantity), then the per-pair means of the generated maps."""
    whole = [r for r in rows if np.isfinite(r["real_cells"])]
    pairs = [r for r in rows if not np.isfinite(r["real_cells"])]
    lines = ["| set | n | quantity | generated | real | ratio |", "|---|---|---|---|---|---|"]
    for r in whole:
        for key, heading in COMPARED:
            gen, real = r[f"gen_{key}"], r[f"real_{key}"]
            lines.append(f"| {r['group']} | {r['n']} | {heading} | {gen:.3f} | {real:.3f} | {gen / real:.3f} |")
    if pairs:
        lines += ["", "| group | n | " + " | ".join(h for _, h in COMPARED) + " |",
                  "|---|---|" + "---|" * len(COMPARED)]
        for r in pairs:
            lines.append(f"| {r['group']} | {r['n']} | " + " | ".join(f"{r[f'gen_{k}']:.2f}" for k, _ in COMPARED) + " |")
    return "\n".join(lines)
