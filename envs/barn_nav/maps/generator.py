"""BARN's cellular-automaton obstacle generator, vectorized over a batch of maps.

The automaton (Perille et al. 2020, the BARN world generator):

1. **Fill.** The wall rows ``r = 0`` and ``r = 29`` (the lines that continue the
   corridor's side walls) are filled; every other cell is filled independently
   with probability ``fill_prob``.
2. **Smooth** ``smooth_iters`` times. Each pass reads only the previous grid:
   a cell with at least ``SmoothingRule.fill_at`` (5) filled cells among its 8
   neighbours becomes filled, one with at most ``SmoothingRule.clear_at`` (1)
   becomes empty, any other keeps its state. Neighbours beyond the wall rows
   (``r = -1``, ``r = 30``) count as filled, neighbours beyond the open edges
   (``c = -1``, ``c = 30``: the field's entry and exit sides) count as empty.
   The wall rows are filled again after every pass.
3. **Reject** maps without a 4-connected lattice route clear of obstacles by
   ``ROUTE_INFLATION`` (2) cells (:func:`barn_nav.maps.paths.has_inflated_route`, BARN's flood
   fill over the four cardinal neighbours of the inflated map) or without the robot's C-space
   route (:func:`barn_nav.maps.paths.has_route`, which the simulator's route field needs; for
   ``inflation >= 1`` the first implies it, so it matters for ``inflation=0`` only). The
   published worlds all pass this rule and only 27% pass a 3-cell one; the bare C-space rule
   alone admits gaps that fit the robot only head-on, which none of them has
   (``docs/maps.md``, "Acceptance rule").

A design set covers 12 ``(p, s)`` pairs. The default set (``design="per_pair"``) redraws
until every pair has the same number of accepted maps (25), as BARN's 300 = 12 x 25 worlds;
``design="equal_draws"`` draws in rounds of one map per pair and keeps the accepted ones, so
dense pairs, rejected more often, contribute fewer maps.

Published worlds hold no cylinder in a cell whose 8 neighbours are all filled (such a cylinder
can be neither reached nor seen); grids here keep those cells, so obstacle counts are compared
after :func:`hollow` (``docs/maps.md``).

The edge rule matches the real worlds: on the 300 published worlds, interior
cells of the edge columns ``c = 0`` and ``c = 29`` are occupied 6.4% and 7.2% of
the time against 12-14% for the other columns, which is what counting the
missing neighbours as empty produces (counting them as filled would raise the
edge columns above the interior instead). The measured comparison is in
``docs/maps.md``.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from barn_nav.geometry import GRID_SIZE, WALL_ROWS
from barn_nav.maps.paths import ROUTE_INFLATION, has_inflated_route, has_route, shortest_paths
from barn_nav.maps.taskset import TaskError, TaskSet

#: the BARN design: fill probabilities x smoothing passes; 300 maps, 25 per pair
FILL_PROBS: tuple[float, ...] = (0.15, 0.20, 0.25, 0.30)
SMOOTH_ITERS: tuple[int, ...] = (2, 3, 4)
MAPS_PER_PAIR: int = 25


@dataclasses.dataclass(frozen=True)
class SmoothingRule:
    """Thresholds of one smoothing pass (counts of filled cells among the 8 neighbours)."""

    fill_at: int = 5
    clear_at: int = 1


def parameter_pairs() -> list[tuple[float, int]]:
    """The ``(fill_prob, smooth_iters)`` pairs of the BARN design, in set order (p major)."""
    return [(p, s) for p in FILL_PROBS for s in SMOOTH_ITERS]


def neighbour_counts(grids: np.ndarray) -> np.ndarray:
    """Filled cells among each cell's 8 neighbours, ``[N, 30, 30] bool -> [N, 30, 30] uint8``.

    Cells beyond the wall rows count as filled (corners included), cells beyond the open edges
    as empty.
    """
    padded = np.pad(grids, ((0, 0), (0, 0), (1, 1)), constant_values=False)
    padded = np.pad(padded, ((0, 0), (1, 1), (0, 0)), constant_values=True).astype(np.uint8)
    n, h, w = grids.shape
    total = np.zeros((n, h, w), dtype=np.uint8)
    for dr in (0, 1, 2):
        for dc in (0, 1, 2):
            if dr != 1 or dc != 1:
                total += padded[:, dr : dr + h, dc : dc + w]
    return total


def smooth(grids: np.ndarray, rule: SmoothingRule = SmoothingRule()) -> np.ndarray:
    """One smoothing pass over ``[N, 30, 30]`` bool grids (a new array; wall rows stay filled)."""
    counts = neighbour_counts(grids)
    out = np.where(counts >= rule.fill_at, True, np.where(counts <= rule.clear_at, False, grids))
    out[:, list(WALL_ROWS), :] = True
    return out


def random_fill(rng: np.random.Generator, n: int, fill_prob: float) -> np.ndarray:
    """Initial grids ``[n, 30, 30]`` bool: wall rows filled, other cells filled with ``fill_prob``."""
    grids = rng.random((n, GRID_SIZE, GRID_SIZE)) < fill_prob
    grids[:, list(WALL_ROWS), :] = True
    return grids


def cellular_automaton(
    rng: np.random.Generator, n: int, fill_prob: float, smooth_iters: int, rule: SmoothingRule = SmoothingRule()
) -> np.ndarray:
    """``n`` automaton grids ``[n, 30, 30]`` bool, before the route check."""
    grids = random_fill(rng, n, fill_prob)
    for _ in range(smooth_iters):
        grids = smooth(grids, rule)
    return grids


def acceptable(grids: np.ndarray, inflation: int = ROUTE_INFLATION) -> np.ndarray:
    """The generator's acceptance test, ``[N, 30, 30] -> [N]`` bool: BARN's clearance rule
    (:func:`~barn_nav.maps.paths.has_inflated_route`, a 4-connected lattice route ``inflation``
    cells clear) and the robot's C-space route (:func:`~barn_nav.maps.paths.has_route`, which
    the simulator's route field needs), the latter tested only on the maps that pass the former.
    Every accepted map thus has a route in the simulator's sense; for ``inflation >= 1`` the
    first test implies the second, and ``inflation=0`` is ``has_route`` alone (a C-space route
    always keeps a bare lattice route: each of its points lies within 0.11 m of a cell centre,
    which a cylinder 0.29 m away cannot occupy)."""
    ok = has_inflated_route(grids, inflation)
    ok[ok] = has_route(grids[ok])
    return ok


def hollow(grids: np.ndarray) -> np.ndarray:
    """Grids without the cells whose 8 neighbours are all filled, as the published worlds store
    them (``[N, 30, 30]`` bool, a new array; wall rows unchanged). Such a cylinder is enclosed by
    touching ones, so removing it changes no lidar range, collision or route."""
    grids = np.asarray(grids, dtype=bool)
    out = grids & (neighbour_counts(grids) < 8)
    out[..., list(WALL_ROWS), :] = grids[..., list(WALL_ROWS), :]
    return out


def _check_params(n: int, fill_prob: float, smooth_iters: int) -> None:
    if n < 0:
        raise TaskError(f"number of maps must be >= 0, got {n}")
    if not 0.0 <= fill_prob < 1.0:
        raise TaskError(f"fill probability must be in [0, 1), got {fill_prob}")
    if smooth_iters < 0:
        raise TaskError(f"smoothing passes must be >= 0, got {smooth_iters}")


def draw_routable(
    rng: np.random.Generator,
    n: int,
    fill_prob: float,
    smooth_iters: int,
    rule: SmoothingRule = SmoothingRule(),
    max_draws: int = 10_000,
    inflation: int = ROUTE_INFLATION,
) -> tuple[np.ndarray, int]:
    """:func:`generate_grids` that also returns how many automaton maps were drawn."""
    _check_params(n, fill_prob, smooth_iters)
    kept: list[np.ndarray] = [np.zeros((0, GRID_SIZE, GRID_SIZE), dtype=bool)]
    n_kept = drawn = accepted = 0
    while n_kept < n:
        rate = (accepted + 1) / (drawn + 1)
        batch = int(min(max((n - n_kept) / rate * 1.1, 16), 16384))
        grids = cellular_automaton(rng, batch, fill_prob, smooth_iters, rule)
        ok = acceptable(grids, inflation)
        drawn += batch
        accepted += int(ok.sum())
        take = grids[ok][: n - n_kept]
        kept.append(take)
        n_kept += len(take)
        if n_kept < n and drawn >= max_draws * max(n, 1):
            raise TaskError(f"p={fill_prob}, s={smooth_iters}: only {accepted} of {drawn} maps were accepted")
    return np.concatenate(kept), drawn


def generate_grids(
    rng: np.random.Generator,
    n: int,
    fill_prob: float,
    smooth_iters: int,
    rule: SmoothingRule = SmoothingRule(),
    max_draws: int = 10_000,
    inflation: int = ROUTE_INFLATION,
) -> np.ndarray:
    """``n`` routable BARN grids ``[n, 30, 30]`` bool (automaton with rejection).

    Maps are drawn in batches sized by the acceptance rate seen so far; the accepted ones keep
    their draw order, so the result depends only on ``rng``'s state and the arguments.

    Args:
        rng: numpy generator (advanced by the call).
        n: number of maps.
        fill_prob: probability p that a non-wall cell starts filled.
        smooth_iters: smoothing passes s.
        rule: smoothing thresholds.
        max_draws: give up (``TaskError``) after drawing ``max_draws * max(n, 1)`` maps.
        inflation: route clearance in lattice cells of the acceptance test (:func:`acceptable`).
    """
    return draw_routable(rng, n, fill_prob, smooth_iters, rule, max_draws, inflation)[0]


def pair_rngs(seed: int, n_pairs: int) -> list[np.random.Generator]:
    """One independent generator per parameter pair, all derived from ``seed``."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n_pairs)]


@dataclasses.dataclass(frozen=True)
class EqualDraws:
    """Routable maps out of equally many automaton draws per pair (see :func:`draw_equal_rounds`).

    Attributes:
        grids: ``[n, 30, 30]`` bool, ordered pair by pair (:func:`parameter_pairs` order), each
            pair's maps in draw order.
        pair: ``[n]`` int, index into :func:`parameter_pairs` of each map.
        rounds: number of draws made per pair (every pair drew this many maps).
    """

    grids: np.ndarray
    pair: np.ndarray
    rounds: int


def draw_equal_rounds(
    seed: int,
    n: int,
    rule: SmoothingRule = SmoothingRule(),
    max_draws: int = 10_000,
    block: int | None = None,
    inflation: int = ROUTE_INFLATION,
) -> EqualDraws:
    """``n`` routable maps from draw rounds of one automaton map per ``(p, s)`` pair.

    Round ``k`` is the ``k``-th draw of every pair's generator (:func:`pair_rngs`). The routable
    maps are ordered by ``(round, pair)`` and the first ``n`` kept, so each pair contributes in
    proportion to its acceptance rate, as in a BARN-style run that draws equally often per pair
    and discards unroutable maps. Rounds are drawn in blocks (``block`` per pair, sized from the
    acceptance seen so far when ``None``); the result does not depend on the block size because
    each pair's generator is consumed in draw order.

    Raises:
        TaskError: after ``max_draws * max(n, 1)`` draws in all without ``n`` routable maps.
    """
    if n < 0:
        raise TaskError(f"number of maps must be >= 0, got {n}")
    pairs = parameter_pairs()
    rngs = pair_rngs(seed, len(pairs))
    found_rounds: list[np.ndarray] = [np.zeros(0, np.int64)]
    found_pairs: list[np.ndarray] = [np.zeros(0, np.int64)]
    found_grids: list[np.ndarray] = [np.zeros((0, GRID_SIZE, GRID_SIZE), dtype=bool)]
    rounds = accepted = 0
    while accepted < n:
        if rounds * len(pairs) >= max_draws * max(n, 1):
            raise TaskError(f"equal-draws design: only {accepted} of {rounds * len(pairs)} maps were accepted")
        rate = (accepted + 1) / (rounds * len(pairs) + 1)
        k = block or int(min(max((n - accepted) / (rate * len(pairs)) * 1.1, 16), 8192))
        for j, ((p, s), rng) in enumerate(zip(pairs, rngs)):
            grids = cellular_automaton(rng, k, p, s, rule)
            ok = np.flatnonzero(acceptable(grids, inflation))
            found_rounds.append(rounds + ok)
            found_pairs.append(np.full(len(ok), j))
            found_grids.append(grids[ok])
            accepted += len(ok)
        rounds += k
    round_of, pair_of = np.concatenate(found_rounds), np.concatenate(found_pairs)
    keep = np.lexsort((pair_of, round_of))[:n]
    keep = keep[np.lexsort((round_of[keep], pair_of[keep]))]  # stored pair by pair, draw order within
    used = int(round_of[keep].max()) + 1 if n else 0
    return EqualDraws(grids=np.concatenate(found_grids)[keep], pair=pair_of[keep], rounds=used)


#: ``generate_taskset`` designs: accepted maps out of equal draws per pair, or a fixed count per pair
DESIGNS: tuple[str, ...] = ("equal_draws", "per_pair")


def generate_taskset(
    seed: int = 0,
    n_per_pair: int = MAPS_PER_PAIR,
    with_metrics: bool = True,
    design: str = "per_pair",
    n_maps: int | None = None,
    inflation: int = ROUTE_INFLATION,
) -> TaskSet:
    """A BARN design set over the 12 ``(p, s)`` pairs of :func:`parameter_pairs`.

    Designs:

    - ``"per_pair"`` (default): exactly ``n_per_pair`` accepted maps per pair (rejection per
      pair), as BARN's 12 x 25 worlds; with the default ``inflation`` this matches the
      published set's obstacle count (``docs/maps.md``).
    - ``"equal_draws"``: ``n_maps`` accepted maps (default ``12 * n_per_pair``) out of rounds of
      one draw per pair (:func:`draw_equal_rounds`), so each pair's count follows its
      acceptance rate.

    Tasks are ordered pair by pair (p major, then s) and named ``gen_p0.20_s3_0004`` (index
    within the pair). With ``with_metrics`` the shortest paths, their lengths and the five
    difficulty metrics are filled in; ``split`` is left unassigned (see
    :func:`barn_nav.maps.dataset.assign_split`). ``inflation`` is the acceptance test's route
    clearance in lattice cells (:func:`acceptable`; 0: the robot's C-space route only).
    """
    if design not in DESIGNS:
        raise TaskError(f"unknown design {design!r} (expected one of {', '.join(DESIGNS)})")
    pairs = parameter_pairs()
    attrs = {"source": "generator", "seed": int(seed), "design": design, "inflation": int(inflation)}
    if design == "per_pair":
        if n_maps is not None:
            raise TaskError("the per_pair design takes n_per_pair, not n_maps")
        grids = np.concatenate([
            generate_grids(rng, n_per_pair, p, s, inflation=inflation)
            for (p, s), rng in zip(pairs, pair_rngs(seed, len(pairs)))
        ])
        pair = np.repeat(np.arange(len(pairs)), n_per_pair)
        attrs["n_per_pair"] = int(n_per_pair)
    else:
        n_maps = len(pairs) * n_per_pair if n_maps is None else n_maps
        drawn = draw_equal_rounds(seed, n_maps, inflation=inflation)
        grids, pair = drawn.grids, drawn.pair
        attrs.update(n_maps=int(n_maps), rounds=drawn.rounds)
    index_in_pair = np.arange(len(pair)) - np.searchsorted(pair, pair)
    names = [f"gen_p{pairs[j][0]:.2f}_s{pairs[j][1]}_{k:04d}" for j, k in zip(pair, index_in_pair)]
    ts = TaskSet.from_grids(
        grids,
        names=names,
        fill_prob=np.array([pairs[j][0] for j in pair], np.float32),
        smooth_iters=np.array([pairs[j][1] for j in pair], np.int16),
        attrs=attrs,
    )
    if with_metrics:
        from barn_nav.maps.metrics import batch_difficulty_metrics

        lengths, paths = shortest_paths(grids)
        ts = ts.with_paths(paths)
        ts.path_length = lengths.astype(np.float32)
        ts.metrics = batch_difficulty_metrics(grids, paths).astype(np.float32)
    return ts


def acceptance_rates(seed: int = 0, n: int = 2000, inflation: int = ROUTE_INFLATION) -> np.ndarray:
    """Fraction of automaton maps :func:`acceptable`, per pair of :func:`parameter_pairs`, ``[12]``."""
    pairs = parameter_pairs()
    return np.array([
        acceptable(cellular_automaton(rng, n, p, s), inflation).mean()
        for (p, s), rng in zip(pairs, pair_rngs(seed, len(pairs)))
    ])


def bench_maps(n: int = 3000, seed: int = 0, design: str = "per_pair") -> dict[str, float]:
    """Time the generation incl. rejection of ``n`` accepted maps (grids only, no paths).

    ``design`` as in :func:`generate_taskset`: ``"per_pair"`` (the default set's design, ``n``
    spread evenly over the 12 pairs) or ``"equal_draws"``. Returns ``{"maps", "seconds",
    "maps_per_s", "draws_per_map"}``; ``draws_per_map`` is the number of automaton maps drawn per
    accepted map.
    """
    if design not in DESIGNS:
        raise TaskError(f"unknown design {design!r} (expected one of {', '.join(DESIGNS)})")
    pairs = parameter_pairs()
    start = time.perf_counter()
    if design == "equal_draws":
        drawn = draw_equal_rounds(seed, n).rounds * len(pairs)
    else:
        counts = [n // len(pairs) + (k < n % len(pairs)) for k in range(len(pairs))]
        drawn = sum(draw_routable(rng, k, p, s)[1] for (p, s), rng, k in zip(pairs, pair_rngs(seed, len(pairs)), counts))
    seconds = time.perf_counter() - start
    return {"maps": float(n), "seconds": seconds, "maps_per_s": n / seconds, "draws_per_map": drawn / max(n, 1)}
