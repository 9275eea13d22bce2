"""The report of a paper experiment: tables, figures and markdown from an experiment directory.

An experiment directory (``gcl experiment paper`` writes one) holds one run directory
(:mod:`gcl.runs`) per method and seed, and optionally ``experiment.json``::

    EXP/experiment.json          methods, seeds, preset, overrides, git, protocol and the commands
                                 that ran it ({"argv", "started", "wall_s", "device", ...} each)
    EXP/<method>/s<seed>/        a gcl train run: config.yaml, meta.json, metrics.csv,
                                 eval/test.json, media/tasks_<pct>.npz (the task snapshots)

:func:`load_experiment` reads it (:class:`Experiment`); :func:`write_report` writes
``<out>/<name>.md``, ``<out>/<name>.json`` (the numbers of every table) and the figures
``<out>/<name>/*.png``, linked from the markdown by relative paths, so ``<out>`` can be copied
as it is (``--out docs`` gives ``docs/results.md`` and ``docs/results/*.png``). The report holds:

* Table II: the test metrics of every method, mean +- std over seeds (sample std, ddof 1) and a
  95% percentile bootstrap interval of the mean over seeds (:data:`BOOTSTRAP`), beside the
  paper's numbers (:data:`PAPER_TABLE_II`).
* Table III: each ablation's test success and GCL's relative gain over it,
  ``100 (GCL / ablation - 1)`` %, the paper's formula (its gains follow from its successes).
* "What holds here": each of the paper's orderings (:data:`PAPER_CLAIMS`) checked on the measured
  means, with a bootstrap interval of the difference; the paper's curriculum claim (GCL's tasks
  gain obstacles over training, :data:`PAPER_TREND_CLAIM`) on the tasks the runs gave; a note when
  Base RL is near the ceiling (:data:`CEILING_SUCCESS`); how the absolute values stand against
  the paper's (:func:`paper_offsets`).
* Figures: the curriculum progression (shortest path length of the tasks given, paper Fig. 4, with
  the tasks' density and path length in the first and last quarter of training: :func:`curriculum_trend`),
  validation success (learning curves), both against student env-steps with a seed band
  (+- one std), GCL's tasks at 25/50/75/100 % of training (paper Fig. 5), and test success by
  the generator's fill probability (BARN's difficulty).
* The speed of learning (student env-steps to a common level of validation success), the
  per-difficulty table, the protocol's facts (student and antagonist env-steps per method, config
  keys that differ between methods, whether Base RL's validation success had levelled off by the
  end of the budget: :data:`PLATEAU_RISE`) and the hardware, commit, commands and wall times.

Every error about the directory's contents is a :class:`~gcl.errors.UserError` naming the file.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shlex
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from gcl.errors import UserError
from gcl.evaluate import METRIC_NAMES
from gcl.logging import MetricsCSV
from gcl.runs import RunDir, atomic_open, write_text_atomic
from gcl.trainer import SNAPSHOT_FRACTIONS

#: the methods of the paper, config name -> the paper's name, in the paper's order
METHODS: dict[str, str] = {
    "base_rl": "Base RL", "manual_cl": "Manual CL", "clutr": "CLUTR", "gcl": "GCL",
    "gcl_wo_real": "GCL w/o real", "gcl_wo_task": "GCL w/o task", "gcl_wo_perf": "GCL w/o performance",
}
#: the methods of the paper's Table II and the left panel of its Fig. 4
MAIN_METHODS = ("base_rl", "manual_cl", "clutr", "gcl")
#: the ablations of Table III (and, with GCL, the right panel of Fig. 4)
ABLATIONS = ("gcl_wo_real", "gcl_wo_task", "gcl_wo_perf")
#: Table II's metrics (keys of :data:`gcl.evaluate.METRIC_NAMES`)
TABLE_II_METRICS = ("success_rate", "progress", "avg_steps", "avg_reward", "avg_speed", "barn_score")
#: metrics where lower is better (the paper's down arrow); higher is better for the others
LOWER_IS_BETTER = frozenset({"avg_steps"})
#: decimals of a metric in the tables (default 2, as in the paper)
DIGITS = {"barn_score": 3}

#: the paper's Table II: test metrics, mean and std over three runs
PAPER_TABLE_II: dict[str, dict[str, tuple[float, float]]] = {
    "base_rl": {"success_rate": (76.16, 4.47), "progress": (64.06, 2.38), "avg_steps": (36.41, 0.15),
                "avg_reward": (18.36, 0.84), "avg_speed": (1.97, 0.01)},
    "manual_cl": {"success_rate": (76.83, 5.02), "progress": (66.17, 2.47), "avg_steps": (36.65, 0.22),
                  "avg_reward": (19.19, 1.17), "avg_speed": (1.99, 0.00)},
    "clutr": {"success_rate": (76.67, 2.74), "progress": (66.52, 4.23), "avg_steps": (36.70, 0.28),
              "avg_reward": (18.39, 0.65), "avg_speed": (1.97, 0.01)},
    "gcl": {"success_rate": (81.85, 2.51), "progress": (68.89, 2.77), "avg_steps": (36.99, 0.57),
            "avg_reward": (19.45, 0.77), "avg_speed": (1.94, 0.01)},
}
#: the paper's Table III: test success (%) of the ablations (GCL's is Table II's)
PAPER_ABLATION_SUCCESS: dict[str, float] = {"gcl_wo_real": 76.36, "gcl_wo_task": 79.86, "gcl_wo_perf": 77.69}
#: the paper's Table I (hyperparameters): what, the config key that holds it, the paper's value. The
#: teacher's keys exist only in the methods with a teacher. The latent task dimension (32) is the VAE's.
PAPER_TABLE_I: tuple[tuple[str, str, float], ...] = (
    ("Parallel environments", "env.num_envs", 128),
    ("Training epochs (PPO iterations)", "trainer.iterations", 5000),
    ("Student learning rate", "ppo.lr", 3e-4),
    ("Student PPO epochs", "ppo.epochs", 5),
    ("Student discount factor", "ppo.gamma", 0.99),
    ("Teacher learning rate", "method.teacher.ppo.lr", 1e-4),
    ("Teacher PPO epochs", "method.teacher.ppo.epochs", 10),
    ("Teacher discount factor", "method.teacher.ppo.gamma", 0.99),
)


@dataclasses.dataclass(frozen=True)
class Claim:
    """An ordering the paper reports: ``better`` beats ``worse`` on ``metric`` (in its direction)."""

    better: str
    worse: str
    metric: str
    source: str


#: the paper's orderings the report checks (Sec. IV-B: GCL has the highest success, progress and reward;
#: Sec. IV-C: each ablation loses success, real data most, then performance history, then task awareness)
PAPER_CLAIMS: tuple[Claim, ...] = (
    *(Claim("gcl", m, "success_rate", "Table II") for m in ("base_rl", "manual_cl", "clutr")),
    *(Claim("gcl", m, "success_rate", "Table III") for m in ABLATIONS),
    *(Claim("gcl", m, "progress", "Table II") for m in ("base_rl", "manual_cl", "clutr")),
    *(Claim("gcl", m, "avg_reward", "Table II") for m in ("base_rl", "manual_cl", "clutr")),
    Claim("gcl_wo_perf", "gcl_wo_real", "success_rate", "Table III"),
    Claim("gcl_wo_task", "gcl_wo_perf", "success_rate", "Table III"),
)


@dataclasses.dataclass(frozen=True)
class BootstrapConfig:
    """The percentile bootstrap over seeds: ``resamples`` draws with replacement, seeded by ``seed``."""

    resamples: int = 10_000
    level: float = 0.95
    seed: int = 0


BOOTSTRAP = BootstrapConfig()
#: Base RL's mean test success (%) from which the report says the test maps are near the ceiling
CEILING_SUCCESS = 90.0
#: the common level of the learning-speed table: this fraction of the best method's final validation success
LEARNING_SPEED_FRACTION = 0.8
#: the curriculum curves are a trailing mean over this fraction of each run's iterations
SMOOTH_FRACTION = 0.02
#: Base RL's validation success has levelled off when it rose at most this many points over the last quarter
PLATEAU_RISE = 5.0
#: the column of cumulative student env-steps (x of the curves; the trainer logs it every iteration)
STUDENT_STEPS = "perf/student_env_steps"
#: the report's heading unless ``gcl report --title`` gives another
REPORT_TITLE = "GCL on BARN: the paper's experiment reproduced"
#: the curriculum trend compares the tasks given in this first and last share of a run's logged iterations
TREND_SHARE = 0.25
#: the task measures of the curriculum trend: metrics column -> its name in the report (and decimals)
TASK_MEASURES: dict[str, tuple[str, int]] = {"curriculum/task_density": ("obstacle density", 3),
                                             "curriculum/task_path_length": ("shortest path (m)", 2)}
#: the paper's curriculum claim the trend checks (Sec. V-C, Fig. 5: GCL's environments gain obstacles as
#: training goes on): this method's tasks, this measure rising from the first to the last share
PAPER_TREND_CLAIM = ("gcl", "curriculum/task_density")
#: the percentages of training of the task snapshots (media/tasks_<pct>.npz)
SNAPSHOT_PERCENTS = tuple(int(round(100 * f)) for f in SNAPSHOT_FRACTIONS)
#: most tasks per snapshot drawn in the environment figure
SNAPSHOT_TASKS_SHOWN = 4

_SEED_DIR = re.compile(r"^s(\d+)$")


# ---------------------------------------------------------------- loading
def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{path}: not a readable JSON file ({exc.__class__.__name__}: {exc})") from None


def _read_metrics(path: Path) -> dict[str, np.ndarray]:
    """``metrics.csv`` as float columns (empty cells NaN), rows in iteration order."""
    try:
        rows = MetricsCSV(path).rows
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise UserError(f"{path}: not a readable metrics file ({exc.__class__.__name__}: {exc})") from None
    columns: dict[str, list[float]] = {}
    for i, row in enumerate(rows):
        if None in row or "iteration" not in row:
            raise UserError(f"{path}: row {i + 2} does not match the header (not a gcl metrics file)")
        for key, value in row.items():
            try:
                columns.setdefault(key, []).append(math.nan if value in ("", None) else float(value))
            except ValueError:
                raise UserError(f"{path}: row {i + 2}, column {key!r}: {value!r} is not a number") from None
    return {k: np.asarray(v, np.float64) for k, v in columns.items()}


@dataclasses.dataclass
class SeedRun:
    """One run of an experiment (a run directory).

    Attributes:
        method: the method's directory name (its config name).
        seed: from the directory name ``s<seed>``.
        run: the run's paths.
        config: ``config.yaml`` as a dict.
        meta: ``meta.json`` (empty when absent).
        metrics: ``metrics.csv`` columns, ``[iterations]`` float arrays (NaN where not logged).
        test: ``eval/test.json`` (:class:`gcl.evaluate.EvalResult` JSON), ``None`` until the run finished.
    """

    method: str
    seed: int
    run: RunDir
    config: dict
    meta: dict
    metrics: dict[str, np.ndarray]
    test: dict | None

    @property
    def student_steps(self) -> np.ndarray:
        """``[iterations]`` cumulative student env-steps (``perf/student_env_steps``; empty if not logged)."""
        return self.metrics.get(STUDENT_STEPS, np.zeros(0))

    def series(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """``(student env-steps, values)`` of the rows where ``key`` was logged (finite)."""
        y = self.metrics.get(key)
        if y is None:
            return np.zeros(0), np.zeros(0)
        x = self.student_steps
        keep = np.isfinite(y) & np.isfinite(x)
        return x[keep], y[keep]

    def final(self, key: str) -> float:
        """The last logged value of ``key`` (NaN if never logged)."""
        _, y = self.series(key)
        return float(y[-1]) if len(y) else math.nan

    def test_metric(self, key: str) -> float:
        value = (self.test or {}).get("summary", {}).get(key)
        return math.nan if value is None else float(value)


@dataclasses.dataclass
class Experiment:
    """An experiment directory read by :func:`load_experiment`.

    Attributes:
        root: the directory.
        info: ``experiment.json`` (empty when absent).
        runs: method -> its runs, by seed.
        methods: the methods it should hold: ``info["methods"]``, else :data:`METHODS` and any other
            method found, in that order.
        seeds: ``info["seeds"]``, else every seed found.
    """

    root: Path
    info: dict
    runs: dict[str, list[SeedRun]]
    methods: list[str]
    seeds: list[int]

    def finished(self, method: str) -> list[SeedRun]:
        """The runs of ``method`` that have their test evaluation."""
        return [r for r in self.runs.get(method, []) if r.test is not None]

    def reported(self, method: str) -> list[SeedRun]:
        """The runs the curves, budget and learning speed of ``method`` come from: its finished runs,
        or all its runs while none has finished."""
        return self.finished(method) or self.runs.get(method, [])

    @property
    def missing_methods(self) -> list[str]:
        """Methods with no run at all."""
        return [m for m in self.methods if not self.runs.get(m)]

    @property
    def missing_runs(self) -> list[tuple[str, int, str]]:
        """``(method, seed, why)`` of every expected run that has no test result."""
        out = []
        for m in self.methods:
            have = {r.seed: r for r in self.runs.get(m, [])}
            for s in self.seeds:
                if s not in have:
                    out.append((m, s, "not started"))
                elif have[s].test is None:
                    it = int(np.nanmax(have[s].metrics["iteration"])) if len(have[s].metrics.get("iteration", [])) else 0
                    total = have[s].config.get("trainer", {}).get("iterations", "?")
                    out.append((m, s, f"unfinished (iteration {it} of {total}, no eval/test.json)"))
        return out

    def all_runs(self) -> list[SeedRun]:
        return [r for m in self.runs for r in self.runs[m]]


def load_seed_run(method: str, seed: int, path: Path) -> SeedRun:
    """One run directory of an experiment; malformed files raise :class:`UserError`."""
    import yaml
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    run = RunDir(path)
    if not run.config.is_file():
        raise UserError(f"{path}: not a run directory (no config.yaml)")
    try:
        config = OmegaConf.to_container(OmegaConf.load(run.config), resolve=False)
    except (OSError, UnicodeDecodeError, yaml.YAMLError, OmegaConfBaseException) as exc:
        raise UserError(f"{run.config}: not a readable config ({exc.__class__.__name__}: {exc})") from None
    if not isinstance(config, dict):
        raise UserError(f"{run.config}: not a gcl config (not a mapping)")
    meta = _read_json(run.meta) if run.meta.is_file() else {}
    metrics = _read_metrics(run.metrics) if run.metrics.is_file() else {}
    test_path = run.eval_dir / "test.json"
    test = _read_json(test_path) if test_path.is_file() else None
    if test is not None and not (isinstance(test, dict) and isinstance(test.get("summary"), dict)):
        raise UserError(f"{test_path}: not a gcl evaluation result (no summary)")
    return SeedRun(method, seed, run, config, meta if isinstance(meta, dict) else {}, metrics, test)


def load_experiment(root: str | Path) -> Experiment:
    """Read an experiment directory (module docstring).

    Raises :class:`UserError` when ``root`` is not a directory, holds no run ``<method>/s<seed>/``,
    or a file in it is malformed.
    """
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: no such experiment directory")
    info_path = root / "experiment.json"
    info = _read_json(info_path) if info_path.is_file() else {}
    if not isinstance(info, dict):
        raise UserError(f"{info_path}: not an experiment record (not a JSON object)")
    runs: dict[str, list[SeedRun]] = {}
    for method_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        seeds = sorted((int(m.group(1)), p) for p in method_dir.iterdir()  # an empty one: not started yet
                       if p.is_dir() and (m := _SEED_DIR.match(p.name)) and any(p.iterdir()))
        if seeds:
            runs[method_dir.name] = [load_seed_run(method_dir.name, s, p) for s, p in seeds]
    if not runs:
        raise UserError(f"{root}: not an experiment directory (no run directories <method>/s<seed>/ in it; "
                        f"gcl experiment paper writes them)")
    methods = [str(m) for m in info.get("methods") or []] or list(METHODS)
    methods += [m for m in runs if m not in methods]
    seeds = [int(s) for s in info.get("seeds") or []] or sorted({r.seed for rs in runs.values() for r in rs})
    return Experiment(root, info, runs, methods, seeds)


# ------------------------------------------------------------- statistics
@dataclasses.dataclass(frozen=True)
class Stat:
    """A metric over seeds: mean, sample std (NaN for one seed), bootstrap interval ``[lo, hi]`` of the
    mean, and ``n`` the seeds with a defined value (NaN values, e.g. Avg. Steps without a success, left out)."""

    mean: float
    std: float
    lo: float
    hi: float
    n: int

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in dataclasses.asdict(self).items()}


def _finite(values: Iterable[float]) -> np.ndarray:
    x = np.asarray(list(values), np.float64)
    return x[np.isfinite(x)]


def _resampled_means(x: np.ndarray, rng: np.random.Generator, resamples: int) -> np.ndarray:
    """``[resamples]`` means of ``x`` resampled with replacement."""
    return x[rng.integers(0, len(x), size=(resamples, len(x)))].mean(1)


def _percentile_interval(samples: np.ndarray, level: float) -> tuple[float, float]:
    tail = 50.0 * (1.0 - level)
    lo, hi = np.percentile(samples, [tail, 100.0 - tail])
    return float(lo), float(hi)


def bootstrap_mean_interval(values: Iterable[float], config: BootstrapConfig = BOOTSTRAP) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values`` (NaNs dropped; ``(nan, nan)`` if none)."""
    x = _finite(values)
    if len(x) == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(config.seed)
    return _percentile_interval(_resampled_means(x, rng, config.resamples), config.level)


def bootstrap_difference_interval(a: Iterable[float], b: Iterable[float],
                                  config: BootstrapConfig = BOOTSTRAP) -> tuple[float, float]:
    """Percentile bootstrap interval of ``mean(a) - mean(b)``, the two resampled independently."""
    a, b = _finite(a), _finite(b)
    if len(a) == 0 or len(b) == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(config.seed)
    diff = _resampled_means(a, rng, config.resamples) - _resampled_means(b, rng, config.resamples)
    return _percentile_interval(diff, config.level)


def seed_stat(values: Iterable[float], config: BootstrapConfig = BOOTSTRAP) -> Stat:
    """:class:`Stat` of per-seed values."""
    x = _finite(values)
    if len(x) == 0:
        return Stat(math.nan, math.nan, math.nan, math.nan, 0)
    lo, hi = bootstrap_mean_interval(x, config)
    return Stat(float(x.mean()), float(x.std(ddof=1)) if len(x) > 1 else math.nan, lo, hi, len(x))


def relative_gain(gcl: float, other: float) -> float:
    """GCL's gain over ``other`` as the paper's Table III gives it: ``100 (gcl / other - 1)`` %."""
    return 100.0 * (gcl / other - 1.0) if other > 0 else math.nan


# ----------------------------------------------------------------- tables
def table_ii(exp: Experiment) -> dict[str, dict[str, Stat]]:
    """method -> metric -> :class:`Stat` of the test metrics over the finished seeds (:data:`TABLE_II_METRICS`)."""
    return {m: {k: seed_stat(r.test_metric(k) for r in exp.finished(m)) for k in TABLE_II_METRICS}
            for m in exp.methods if exp.finished(m)}


def table_iii(exp: Experiment) -> list[dict]:
    """One row per ablation and GCL: ``method``, ``success`` (:class:`Stat` or None), ``gain`` (GCL's
    relative gain over it, %), and the paper's ``paper_success``, ``paper_gain``."""
    gcl = seed_stat(r.test_metric("success_rate") for r in exp.finished("gcl"))
    paper_gcl = PAPER_TABLE_II["gcl"]["success_rate"][0]
    rows = []
    for m in ABLATIONS:
        runs = exp.finished(m)
        success = seed_stat(r.test_metric("success_rate") for r in runs) if runs else None
        paper = PAPER_ABLATION_SUCCESS[m]
        rows.append({"method": m, "success": success,
                     "gain": relative_gain(gcl.mean, success.mean) if success and gcl.n else math.nan,
                     "paper_success": paper, "paper_gain": relative_gain(paper_gcl, paper)})
    rows.append({"method": "gcl", "success": gcl if gcl.n else None, "gain": math.nan,
                 "paper_success": paper_gcl, "paper_gain": math.nan})
    return rows


def paper_offsets(t2: dict[str, dict[str, Stat]]) -> dict[str, dict[str, int]]:
    """metric -> ``{"higher", "lower", "methods"}``: of the methods with a measured mean and a paper value in
    Table II, how many measured above and below the paper's mean (the absolute scales, not the orderings)."""
    out = {}
    for k in TABLE_II_METRICS:
        pairs = [(t2[m][k].mean, PAPER_TABLE_II[m][k][0]) for m in t2
                 if m in PAPER_TABLE_II and k in PAPER_TABLE_II[m] and t2[m][k].n]
        if pairs:
            out[k] = {"higher": sum(a > b for a, b in pairs), "lower": sum(a < b for a, b in pairs),
                      "methods": len(pairs)}
    return out


def paper_value(method: str, metric: str) -> float:
    """The paper's mean of ``metric`` for ``method`` (NaN where the paper has none)."""
    if method in PAPER_TABLE_II and metric in PAPER_TABLE_II[method]:
        return PAPER_TABLE_II[method][metric][0]
    if metric == "success_rate" and method in PAPER_ABLATION_SUCCESS:
        return PAPER_ABLATION_SUCCESS[method]
    return math.nan


@dataclasses.dataclass(frozen=True)
class ClaimResult:
    """A :class:`Claim` measured: ``ours`` / ``paper`` are the two methods' means ``(better, worse)``;
    ``advantage`` is better's lead in the metric's good direction, ``interval`` its bootstrap interval;
    ``verdict`` one of ``holds``, ``holds in the mean only``, ``does not hold``, ``not measured``."""

    claim: Claim
    ours: tuple[float, float]
    paper: tuple[float, float]
    advantage: float
    interval: tuple[float, float]
    seeds: tuple[int, int]
    verdict: str

    def to_dict(self) -> dict:
        clean = lambda v: None if isinstance(v, float) and not math.isfinite(v) else v
        return {**dataclasses.asdict(self.claim), "ours": [clean(v) for v in self.ours],
                "paper": [clean(v) for v in self.paper], "advantage": clean(self.advantage),
                "interval": [clean(v) for v in self.interval], "seeds": list(self.seeds), "verdict": self.verdict}


def verdict(lead: float, lo: float, seeds: int) -> str:
    """``does not hold`` when ``lead`` <= 0; ``holds`` when the lower end ``lo`` of its bootstrap interval is
    above 0 and every side has at least 2 seeds (``seeds``: the fewest); else ``holds in the mean only``."""
    if lead <= 0:
        return "does not hold"
    return "holds" if seeds >= 2 and lo > 0 else "holds in the mean only"


def check_claim(exp: Experiment, claim: Claim, config: BootstrapConfig = BOOTSTRAP) -> ClaimResult:
    """Does ``claim`` hold on the measured test results?

    ``holds`` when the better method leads and the bootstrap interval of the lead lies above 0;
    ``holds in the mean only`` when it leads but the interval reaches 0 or there are too few seeds
    for one (fewer than 2 of either); ``does not hold`` when it does not lead; ``not measured``
    when either method has no finished run.
    """
    a = _finite(r.test_metric(claim.metric) for r in exp.finished(claim.better))
    b = _finite(r.test_metric(claim.metric) for r in exp.finished(claim.worse))
    paper = (paper_value(claim.better, claim.metric), paper_value(claim.worse, claim.metric))
    if len(a) == 0 or len(b) == 0:
        return ClaimResult(claim, (math.nan, math.nan), paper, math.nan, (math.nan, math.nan),
                           (len(a), len(b)), "not measured")
    sign = -1.0 if claim.metric in LOWER_IS_BETTER else 1.0
    advantage = sign * (a.mean() - b.mean())
    lo, hi = sorted(sign * v for v in bootstrap_difference_interval(a, b, config))
    return ClaimResult(claim, (float(a.mean()), float(b.mean())), paper, float(advantage), (lo, hi),
                       (len(a), len(b)), verdict(advantage, lo, min(len(a), len(b))))


def by_difficulty(exp: Experiment, metric: str = "success_rate") -> dict[str, dict[str, Stat]]:
    """method -> fill probability ``p`` (the test result's ``by_fill_prob`` keys, in order of ``p``) ->
    :class:`Stat` of ``metric`` over seeds. Empty for maps without a fill probability (imported worlds)."""
    out = {}
    for m in exp.methods:
        per_p: dict[str, list[float]] = {}
        for r in exp.finished(m):
            for p, summary in (r.test.get("by_fill_prob") or {}).items():
                value = summary.get(metric)
                per_p.setdefault(p, []).append(math.nan if value is None else float(value))
        if per_p:
            out[m] = {p: seed_stat(per_p[p]) for p in sorted(per_p, key=float)}
    return out


def _share_means(y: np.ndarray, share: float) -> tuple[float, float]:
    """The means of the first and the last ``share`` of ``y`` (at least one value each; NaN if empty)."""
    if len(y) == 0:
        return math.nan, math.nan
    k = max(1, int(round(share * len(y))))
    return float(y[:k].mean()), float(y[-k:].mean())


def curriculum_trend(exp: Experiment, share: float = TREND_SHARE) -> dict[str, dict[str, dict[str, Stat]]]:
    """How the tasks given to the student changed over training, per method that logged them.

    method -> measure (a :data:`TASK_MEASURES` column) -> ``{"first", "last", "change"}``: :class:`Stat`
    over seeds of each run's mean of the measure over the first and the last ``share`` of the iterations
    that logged it, and of ``last - first`` (its bootstrap interval says whether the change is beyond
    seed-to-seed variation). From :meth:`Experiment.reported`.
    """
    out = {}
    for m in exp.methods:
        per: dict[str, dict[str, Stat]] = {}
        for key in TASK_MEASURES:
            pairs = [_share_means(r.series(key)[1], share) for r in exp.reported(m)]
            pairs = [(a, b) for a, b in pairs if math.isfinite(a) and math.isfinite(b)]
            if pairs:
                first, last = np.asarray(pairs).T
                per[key] = {"first": seed_stat(first), "last": seed_stat(last), "change": seed_stat(last - first)}
        if per:
            out[m] = per
    return out


def check_trend_claim(trend: dict[str, dict[str, dict[str, Stat]]],
                      claim: tuple[str, str] = PAPER_TREND_CLAIM) -> dict:
    """The paper's curriculum claim on :func:`curriculum_trend`'s numbers: ``{"method", "measure",
    "first", "last", "change", "verdict"}``, the verdict in the orderings' terms: ``holds`` when the
    bootstrap interval of the mean change lies above 0, ``holds in the mean only`` when the mean rises
    but the interval reaches 0 (or one seed), ``does not hold`` when it does not rise, ``not measured``
    without the method's curriculum log."""
    method, measure = claim
    per = trend.get(method, {}).get(measure)
    if per is None:
        return {"method": method, "measure": measure, "first": None, "last": None, "change": None,
                "verdict": "not measured"}
    change = per["change"]
    return {"method": method, "measure": measure, **per, "verdict": verdict(change.mean, change.lo, change.n)}


def steps_to_level(run: SeedRun, level: float, key: str = "val/success_rate") -> float:
    """The first student env-step count at which ``key`` reached ``level`` (NaN if it never did)."""
    x, y = run.series(key)
    hit = np.nonzero(y >= level)[0]
    return float(x[hit[0]]) if len(hit) else math.nan


def learning_speed(exp: Experiment, fraction: float = LEARNING_SPEED_FRACTION) -> dict:
    """Student env-steps to a common level of validation success.

    The level is ``fraction`` of the highest final validation success among the methods (mean over
    seeds of each run's last ``val/success_rate``). Returns ``{"level": %, "methods": {method:
    {"final": Stat, "steps": Stat of the seeds that reached it, "reached": k, "runs": n,
    "at": {25|50|75|100: mean val success at that % of the budget}}}}``.
    """
    finals = {m: seed_stat(r.final("val/success_rate") for r in exp.reported(m)) for m in exp.methods}
    best = max((s.mean for s in finals.values() if s.n), default=math.nan)
    level = fraction * best if math.isfinite(best) and best > 0 else math.nan
    out = {}
    for m in exp.methods:
        runs = exp.reported(m)
        if not runs or not finals[m].n:
            continue
        steps = [steps_to_level(r, level) for r in runs] if math.isfinite(level) else []
        at = {}
        for pct in SNAPSHOT_PERCENTS:
            vals = []
            for r in runs:
                x, y = r.series("val/success_rate")
                if len(x):
                    cut = np.nonzero(x <= x[-1] * pct / 100.0 + 1e-9)[0]
                    vals.append(y[cut[-1]] if len(cut) else math.nan)
            at[pct] = seed_stat(vals).mean
        out[m] = {"final": finals[m], "steps": seed_stat(steps), "reached": int(np.isfinite(steps).sum()),
                  "runs": len(runs), "at": at}
    return {"level": level, "methods": out}


def budget(exp: Experiment) -> dict[str, dict]:
    """method -> ``student`` / ``antagonist`` env-steps (:class:`Stat` of each run's total), ``wall_s``
    (training wall time per run, ``perf/wall_time_s``), ``iterations``; over :meth:`Experiment.reported`.
    ``method_wall_s`` is the method's training wall time: the longest of its runs when its seeds trained
    as one batch (``<method>/seeds.json``: each seed logs the batch's time), else their sum."""
    out = {}
    for m in exp.methods:
        runs = exp.reported(m)
        if not runs:
            continue
        last = lambda r, arr: float(arr[-1]) if len(arr) else math.nan
        student = [last(r, r.student_steps) for r in runs]
        frames = [last(r, r.metrics.get("frames", np.zeros(0))) for r in runs]
        walls = _finite(r.final("perf/wall_time_s") for r in runs)
        batched = (exp.root / m / "seeds.json").is_file()
        out[m] = {"student": seed_stat(student), "antagonist": seed_stat(np.subtract(frames, student)),
                  "wall_s": seed_stat(walls),
                  "method_wall_s": float(walls.max() if batched else walls.sum()) if len(walls) else math.nan,
                  "iterations": seed_stat(last(r, r.metrics.get("iteration", np.zeros(0))) for r in runs)}
    return out


#: config keys that name a run rather than set it up (left out of the comparison between methods)
_RUN_KEYS = ("seed", "run_dir", "runs_root", "resume", "method", "logger")


def _flatten(d: Mapping, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = json.dumps(v, sort_keys=True) if isinstance(v, (list, dict)) else v
    return out


def _flat_configs(exp: Experiment, skip: Iterable[str] = ()) -> dict[tuple[str, int], dict[str, Any]]:
    """Each run's config as dotted keys, its top-level ``skip`` sections left out: ``(method, seed)`` -> keys."""
    skip = set(skip)
    return {(r.method, r.seed): _flatten({k: v for k, v in r.config.items() if k not in skip})
            for r in exp.all_runs()}


def config_differences(exp: Experiment) -> dict[str, dict[str, list]]:
    """Config keys outside ``method`` (and the run's own name, seed and logger) whose value differs
    between runs: key -> method -> the values its runs used. Empty when every method trained alike."""
    flat = _flat_configs(exp, skip=_RUN_KEYS)
    keys = sorted({k for f in flat.values() for k in f})
    out = {}
    for key in keys:
        values = {repr(f.get(key)) for f in flat.values()}
        if len(values) > 1:
            per_method: dict[str, list] = {}
            for (m, _), f in flat.items():
                if f.get(key) not in per_method.setdefault(m, []):
                    per_method[m].append(f.get(key))
            out[key] = per_method
    return out


def config_values(exp: Experiment, keys: Iterable[str]) -> dict[str, list]:
    """Each dotted config key -> the distinct values the runs that have it used, in run order."""
    flat = _flat_configs(exp).values()
    return {key: _unique(f.get(key) for f in flat) for key in keys}


def paper_hyperparameters(exp: Experiment) -> list[dict[str, Any]]:
    """Each row of :data:`PAPER_TABLE_I` against the runs: ``name``, ``key``, ``paper`` and ``here`` (the
    distinct values the runs that have the key used), ``same`` (every one equals the paper's)."""
    values = config_values(exp, (key for _, key, _ in PAPER_TABLE_I))
    return [{"name": name, "key": key, "paper": paper, "here": values[key],
             "same": bool(values[key]) and all(isinstance(v, (int, float)) and math.isclose(v, paper)
                                               for v in values[key])}
            for name, key, paper in PAPER_TABLE_I]


#: how the values that neither the paper gives nor the design fixes were chosen (config key, how), for the
#: report's protocol; docs/training.md ("Why the defaults are what they are") has the measurements
PROTOCOL_CHOICES: tuple[tuple[str, str], ...] = (
    ("method.epsilon", "0.5 set before any run (equal shares of real and generated tasks; the paper gives no "
                       "value), not tuned; 0 defines CLUTR and GCL w/o real"),
    ("method.vae.checkpoint", "the real VAE's training epochs: by its reconstruction of the validation maps "
                              "(`docs/gcl.md`), which it never trains on"),
    ("env.reward.time", "validation success of CPU `smoke` runs, 2 seeds each"),
    ("env.reward.progress_distance", "first from the **test** episodes of a GPU run of older code (the robot "
                                     "stopped where the field begins); on the validation maps it ties with the "
                                     "straight line (Base RL `fast`, 3 seeds, 40 iterations: 87.3% validation "
                                     "success each; CPU `smoke` runs tie too), so it is kept for its reason, a "
                                     "potential without that trap, not for a measured gain"),
    ("env.train_time_limit_s", "training statistics (training episodes stuck in place), no evaluation split"),
    ("ppo.minibatch_size", "validation success of Base RL `fast`, 3 seeds, 40 iterations: 87.3% with 4096 "
                           "against 66.7% with 16384 (first picked on test success of older code, 2026-12-12; "
                           "the validation maps give the same answer)"),
    ("trainer.frames_per_env", "the host's time (16 steps x 4096 envs: the same 65,536-step batch as 32 x 2048 "
                               "in half the step calls); validation success of Base RL `fast`, 3 seeds, 40 "
                               "iterations: 82.5% with 16 x 4096 against 85.7% with 32 x 2048"),
    ("trainer.iterations", "the GPU time the experiment had; checked against Base RL's validation plateau "
                           "(above)"),
    ("compile.autocast", "the GPU time (bf16: 18-24% off a 5-seed iteration); validation success of Base RL "
                         "`fast`, 3 seeds, 40 iterations: 82.5% in bf16 against 87.3% in float32, kept by a rule "
                         "fixed before the run (at least 80%)"),
)


def protocol_choices(exp: Experiment) -> list[dict[str, Any]]:
    """:data:`PROTOCOL_CHOICES` with the values the runs used: ``key``, ``here`` (distinct values), ``how``."""
    values = config_values(exp, (key for key, _ in PROTOCOL_CHOICES))
    return [{"key": key, "here": values[key], "how": how} for key, how in PROTOCOL_CHOICES]


# ------------------------------------------------------------- provenance
def _unique(values: Iterable) -> list:
    out = []
    for v in values:
        if v is not None and v not in out:
            out.append(v)
    return out


def provenance(exp: Experiment) -> dict:
    """What made the experiment: ``command`` (first command, shell quoted), ``commands`` (count),
    ``commits`` / ``dirty`` / ``devices`` / ``hosts`` (unique values over experiment.json, its commands
    and every run's meta.json), ``date`` (the first command's or run's start day)."""
    info, metas = exp.info, [r.meta for r in exp.all_runs()]
    commands = [c for c in info.get("commands") or [] if isinstance(c, dict)]
    gits = [g for g in (info.get("git"), *(c.get("git") for c in commands), *(m.get("git") for m in metas))
            if isinstance(g, dict)]
    devices = _unique([*(c.get("device") for c in commands), *(m.get("device") for m in metas)])
    starts = sorted(_unique([*(c.get("started") for c in commands), *(m.get("started") for m in metas)]), key=str)
    return {
        "command": shlex.join(str(a) for a in commands[0]["argv"]) if commands and commands[0].get("argv") else None,
        "commands": len(commands),
        "commits": _unique(g.get("commit") for g in gits),
        "dirty": any(g.get("dirty") for g in gits),
        "devices": devices,
        "hosts": _unique(m.get("host") for m in metas),
        "date": str(starts[0])[:10] if starts else None,
    }


def figure_note(prov: dict) -> str:
    """The note each figure carries: commit, card, date and command (wrapped to the figure by :func:`_save`)."""
    command = prov["command"] or "gcl train runs"
    if prov["commands"] > 1:
        command += f" ({prov['commands']} commands)"
    commit = ", ".join(c[:10] for c in prov["commits"]) or "commit not recorded"
    commit += " (dirty)" if prov["dirty"] else ""
    device = ", ".join(str(d) for d in prov["devices"]) or "device not recorded"
    return f"commit {commit} | {device} | {prov['date'] or 'date not recorded'} | {command}"


# ---------------------------------------------------------------- figures
def method_color(method: str) -> str:
    """A fixed colour per method (the same in every figure)."""
    names = list(METHODS)
    palette = ["#7f7f7f", "#2ca02c", "#9467bd", "#d62728", "#1f77b4", "#ff7f0e", "#8c564b",
               "#e377c2", "#17becf", "#bcbd22"]
    return palette[names.index(method) % len(palette)] if method in names else palette[7 + sum(map(ord, method)) % 3]


def method_label(method: str) -> str:
    return METHODS.get(method, method)


def _trailing_mean(y: np.ndarray, window: int) -> np.ndarray:
    if window <= 1 or len(y) == 0:
        return y
    c = np.concatenate([[0.0], np.cumsum(y)])
    idx = np.arange(1, len(y) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def seed_band(runs: list[SeedRun], key: str, smooth_fraction: float = 0.0):
    """``(x, mean, std, seeds)`` of ``key`` over ``runs`` against student env-steps, or None without data.

    Each run's logged points are (optionally) a trailing mean over ``smooth_fraction`` of its points;
    runs logged at different steps are interpolated onto the union of their steps within the range
    every run covers. ``std`` is 0 with one run.
    """
    series = []
    for r in runs:
        x, y = r.series(key)
        if len(x):
            series.append((x, _trailing_mean(y, max(1, int(round(smooth_fraction * len(y)))))))
    if not series:
        return None
    if all(len(x) == len(series[0][0]) and np.array_equal(x, series[0][0]) for x, _ in series):
        grid, ys = series[0][0], np.stack([y for _, y in series])
    else:
        lo, hi = max(x[0] for x, _ in series), min(x[-1] for x, _ in series)
        grid = np.unique(np.concatenate([x for x, _ in series]))
        grid = grid[(grid >= lo) & (grid <= hi)]
        if len(grid) == 0:
            return None
        ys = np.stack([np.interp(grid, x, y) for x, y in series])
    std = ys.std(0, ddof=1) if len(ys) > 1 else np.zeros(len(grid))
    return grid, ys.mean(0), std, len(ys)


def _new_figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=110, layout="constrained")


def _panel_row(count: int, height: float):
    """A figure of ``count`` panels side by side sharing their y axis: ``(figure, axes [count])``."""
    fig = _new_figure(5.2 * count, height)
    return fig, fig.subplots(1, count, squeeze=False, sharey=True)[0]


#: font size (pt) of the note under each figure
NOTE_FONTSIZE = 6


def _save(fig, path: Path, note: str) -> Path:
    """Write ``fig`` as a PNG with ``note`` under it, wrapped to the figure's width (the layout makes room)."""
    import textwrap

    chars = max(40, int(fig.get_figwidth() * 72 / (0.6 * NOTE_FONTSIZE)))  # a character is about 0.6 em wide
    fig.supxlabel(textwrap.fill(note, chars, break_on_hyphens=False), x=0.005, ha="left",
                  fontsize=NOTE_FONTSIZE, color="#555555", linespacing=1.2)
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png")
    return path


def _panels(exp: Experiment) -> list[tuple[str, list[str]]]:
    """The two panels of the paper's Fig. 4: the main comparison, and GCL with its ablations
    (methods outside both go with the main comparison)."""
    others = [m for m in exp.methods if m not in MAIN_METHODS and m not in ABLATIONS]
    main = [m for m in exp.methods if m in MAIN_METHODS] + others
    ablation = [m for m in ("gcl", *ABLATIONS) if m in exp.methods]
    return [(title, ms) for title, ms in (("Main comparison", main), ("Ablations", ablation))
            if any(exp.runs.get(m) for m in ms)]


def draw_curves(exp: Experiment, key: str, ylabel: str, path: Path, note: str,
                smooth_fraction: float = 0.0) -> Path | None:
    """One panel per :func:`_panels` group: ``key`` against student env-steps, per method the seed
    mean and a +- one std band (:func:`seed_band`) of :meth:`Experiment.reported`. None when no run
    logged ``key``."""
    panels = [(t, [(m, seed_band(exp.reported(m), key, smooth_fraction)) for m in ms])
              for t, ms in _panels(exp)]
    panels = [(t, [(m, b) for m, b in bands if b is not None]) for t, bands in panels]
    panels = [(t, bands) for t, bands in panels if bands]
    if not panels:
        return None
    fig, axes = _panel_row(len(panels), 3.8)
    for ax, (title, bands) in zip(axes, panels):
        for m, (x, mean, std, n) in bands:
            color = method_color(m)
            ax.plot(x, mean, color=color, lw=1.6, marker="o" if len(x) < 20 else None, ms=3,
                    label=f"{method_label(m)} ({n} seeds)")
            ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.18, lw=0)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("student env-steps")
        ax.grid(alpha=0.3, lw=0.5)
        ax.legend(fontsize=7, loc="best")
    axes[0].set_ylabel(ylabel)
    return _save(fig, path, note)


def _snapshot(run: SeedRun, pct: int) -> np.ndarray | None:
    """``[k, 30, 30]`` bool: the task grids of media/tasks_<pct>.npz (the trainer's snapshot at ``pct`` % of
    training), None when the run has no such file."""
    npz = run.run.media / f"tasks_{pct:03d}.npz"
    if not npz.is_file():
        return None
    try:
        with np.load(npz) as data:
            grids = np.asarray(data["grids"], dtype=bool)
    except (OSError, ValueError, KeyError) as exc:
        raise UserError(f"{npz}: not a task snapshot ({exc.__class__.__name__}: {exc})") from None
    if grids.ndim != 3 or grids.shape[1:] != (30, 30):
        raise UserError(f"{npz}: grids has shape {list(grids.shape)}, expected [k, 30, 30]")
    return grids


def draw_environments(run: SeedRun, path: Path, note: str, tasks_shown: int = SNAPSHOT_TASKS_SHOWN) -> dict | None:
    """The paper's Fig. 5 (left): the tasks ``run`` trained on at 25/50/75/100 % of training, one row each.

    From ``media/tasks_<pct>.npz``, each task is drawn by :func:`barn_nav.maps.render.draw_task` with its
    shortest path; the row gives the tasks' mean shortest path length and obstacle density. Returns
    ``{"path", "rows": {pct: {"path_length", "density", "tasks"}}}`` (a row per snapshot the run has), or
    None when it has none.
    """
    snaps = [(pct, g) for pct in SNAPSHOT_PERCENTS if (g := _snapshot(run, pct)) is not None]
    if not snaps:
        return None
    import torch

    from barn_nav.maps.paths import shortest_paths
    from barn_nav.maps.render import draw_task
    from gcl.curriculum.methods import interior_density

    cols = max(1, min(tasks_shown, max(len(g) for _, g in snaps)))
    fig = _new_figure(2.0 * cols, 2.5 * len(snaps) + 0.3)
    axes = fig.subplots(len(snaps), cols, squeeze=False)
    rows = {}
    for row, (pct, grids) in zip(axes, snaps):
        grids = grids[:cols]
        lengths, paths = shortest_paths(grids)
        density = interior_density(torch.as_tensor(grids)).numpy()
        finite = lengths[np.isfinite(lengths)]
        rows[pct] = {"tasks": int(len(grids)), "path_length": float(finite.mean()) if len(finite) else None,
                     "density": float(density.mean())}
        for i, ax in enumerate(row):
            if i < len(grids):
                draw_task(grids[i], ax=ax, path=paths[i])
                if ax.get_legend() is not None:
                    ax.get_legend().remove()
                ax.set_title(f"path {lengths[i]:.1f} m, density {density[i]:.2f}", fontsize=7)
            ax.set_axis_off()
        row[0].text(-0.08, 0.5, f"{pct}%", transform=row[0].transAxes, rotation=90, ha="right", va="center",
                    fontsize=11, weight="bold")
    fig.suptitle(f"Tasks {method_label(run.method)} trained on (seed {run.seed})", fontsize=10)
    return {"path": _save(fig, path, note), "rows": rows}


def draw_difficulty(exp: Experiment, table: dict[str, dict[str, Stat]], path: Path, note: str) -> Path | None:
    """Test success against the generator's fill probability, per method (seed mean, +- std bars)."""
    panels = [(t, [m for m in ms if m in table]) for t, ms in _panels(exp)]
    panels = [(t, ms) for t, ms in panels if ms]
    if not panels:
        return None
    fig, axes = _panel_row(len(panels), 3.6)
    for ax, (title, ms) in zip(axes, panels):
        for i, m in enumerate(ms):
            ps = list(table[m])
            x = np.asarray([float(p) for p in ps]) + (i - (len(ms) - 1) / 2) * 0.004
            mean = np.asarray([table[m][p].mean for p in ps])
            std = np.nan_to_num(np.asarray([table[m][p].std for p in ps]))
            ax.errorbar(x, mean, yerr=std, color=method_color(m), marker="o", ms=3.5, lw=1.3, capsize=2,
                        label=method_label(m))
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("generator fill probability p (denser ->)")
        ax.grid(alpha=0.3, lw=0.5)
        ax.legend(fontsize=7, loc="best")
    axes[0].set_ylabel("test success (%)")
    return _save(fig, path, note)


# --------------------------------------------------------------- markdown
def _num(value: float | None, digits: int = 2) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _signed(value: float, digits: int = 2) -> str:
    return "-" if not math.isfinite(value) else f"{value:+.{digits}f}"


def _stat_cell(stat: Stat | None, digits: int = 2, seeds: int | None = None, interval: bool = True) -> str:
    """``mean ± std [lo, hi]`` (``mean`` alone for one seed), ``(k of n seeds)`` when values are missing."""
    if stat is None or stat.n == 0:
        return "-"
    cell = _num(stat.mean, digits)
    if stat.n > 1:
        cell += f" ± {_num(stat.std, digits)}"
        if interval:
            cell += f" [{_num(stat.lo, digits)}, {_num(stat.hi, digits)}]"
    if seeds is not None and stat.n < seeds:
        cell += f" ({stat.n} of {seeds} seeds)"
    return cell


def _table(header: list[str], rows: list[list[str]], align: str | None = None) -> list[str]:
    align = align or "l" + "r" * (len(header) - 1)
    marks = {"l": "---", "r": "---:"}
    return ["| " + " | ".join(header) + " |", "|" + "|".join(marks[a] for a in align) + "|",
            *("| " + " | ".join(r) + " |" for r in rows)]


def _steps(value: float) -> str:
    if not math.isfinite(value):
        return "-"
    return f"{value / 1e6:.2f} M" if value >= 1e6 else f"{value:,.0f}"


def _arrow(metric: str) -> str:
    return "↓" if metric in LOWER_IS_BETTER else "↑"


def _claim_line(res: ClaimResult) -> str:
    c = res.claim
    metric = METRIC_NAMES[c.metric]
    d = DIGITS.get(c.metric, 2)
    head = f"{method_label(c.better)} > {method_label(c.worse)} on {metric} ({c.source})"
    paper = (f"paper {_num(res.paper[0], d)} vs {_num(res.paper[1], d)}"
             if all(math.isfinite(v) for v in res.paper) else "paper: not reported")
    if res.verdict == "not measured":
        missing = [method_label(m) for m, n in zip((c.better, c.worse), res.seeds) if n == 0]
        return f"- **not measured**: {head}: no finished run of {', '.join(missing)}; {paper}."
    interval = (f", 95% interval of the lead [{_signed(res.interval[0], d)}, {_signed(res.interval[1], d)}]"
                if min(res.seeds) >= 2 else f" (seeds {res.seeds[0]} and {res.seeds[1]}: too few for an interval)")
    return (f"- **{res.verdict}**: {head}: here {_num(res.ours[0], d)} vs {_num(res.ours[1], d)} "
            f"(lead {_signed(res.advantage, d)}{interval}); {paper}.")


def _trend_claim_line(res: dict, trend: dict[str, dict[str, dict[str, Stat]]],
                      reference: str = "base_rl") -> str:
    name, d = TASK_MEASURES[res["measure"]]
    head = f"{method_label(res['method'])}'s tasks gain {name} over training"
    if res["verdict"] == "not measured":
        return f"- **not measured**: {head}: no run of {method_label(res['method'])} logged `{res['measure']}`."
    first, last, change = res["first"], res["last"], res["change"]
    share = f"{TREND_SHARE:.0%}"
    interval = (f", 95% interval of the change [{_signed(change.lo, d)}, {_signed(change.hi, d)}]"
                if change.n >= 2 else " (one seed: no interval)")
    relative = f", {100.0 * change.mean / first.mean:+.1f}%" if first.mean else ""
    ref = trend.get(reference, {}).get(res["measure"])
    ref_text = (f"; {method_label(reference)}'s tasks (no curriculum) changed by {_signed(ref['change'].mean, d)}"
                if ref is not None and reference != res["method"] else "")
    return (f"- **{res['verdict']}**: {head}: mean {name} of the tasks given in the first {share} of the "
            f"iterations {_num(first.mean, d)}, in the last {share} {_num(last.mean, d)} (change "
            f"{_signed(change.mean, d)}{relative}{interval}, {change.n} seeds){ref_text}; the paper shows few "
            "obstacles at 25% of training and the most at 100%.")


def _md_header(exp: Experiment, data: dict, title: str) -> list[str]:
    prov = data["provenance"]
    lines = [f"# {title}", "",
             f"Made by `gcl report` from `{exp.root}`: {len(exp.all_runs())} runs of {len(exp.methods)} methods, "
             f"seeds {', '.join(map(str, exp.seeds))}. Experiment: `{prov['command'] or 'not recorded'}`; "
             f"commit {', '.join(c[:12] for c in prov['commits']) or 'not recorded'}"
             f"{' (dirty working tree)' if prov['dirty'] else ''}; "
             f"device {', '.join(map(str, prov['devices'])) or 'not recorded'}; {prov['date'] or ''}.", ""]
    if exp.missing_methods or exp.missing_runs:
        lines += ["**Missing:** " + "; ".join(
            [*(f"{method_label(m)}: not run" for m in exp.missing_methods),
             *(f"{method_label(m)} seed {s}: {why}" for m, s, why in exp.missing_runs
               if m not in exp.missing_methods)]) + ".", ""]
    return lines


def _md_protocol(exp: Experiment, data: dict) -> list[str]:
    lines = ["## Protocol (measured)", "",
             "Env-steps per run (mean over its runs; the antagonist's are extra and not part of the "
             "student's budget), training iterations and training wall time per run:", ""]
    rows = []
    for m in exp.methods:
        b = data["budget"].get(m)
        if b is None:
            rows.append([method_label(m), "not run", "-", "-", "-"])
            continue
        spread = "" if b["student"].n < 2 or not b["student"].std else f" (± {_steps(b['student'].std)})"
        rows.append([method_label(m), _steps(b["student"].mean) + spread, _steps(b["antagonist"].mean),
                     _num(b["iterations"].mean, 0), _num(b["wall_s"].mean, 1)])
    lines += _table(["Method", "Student env-steps", "Antagonist env-steps", "Iterations", "Wall time (s)"], rows)
    students = {round(b["student"].mean) for b in data["budget"].values() if b["student"].n}
    lines += ["", "Every method got the same student env-steps." if len(students) == 1 else
              "**The methods did not all get the same student env-steps** (see the table).", ""]
    diffs = data["config_differences"]
    if diffs:
        lines += ["Config keys outside `method` that differ between runs:", ""]
        lines += _table(["Key", "Values by method"],
                        [[f"`{k}`", "; ".join(f"{method_label(m)}: {', '.join(map(str, v))}" for m, v in per.items())]
                         for k, per in diffs.items()], "ll")
    else:
        lines += ["Every run has the same config outside `method` (and its seed, run directory and logger)."]
    info = exp.info
    if info.get("preset") is not None or info.get("overrides"):
        lines += ["", f"Preset `{info.get('preset')}`, overrides: "
                  + (", ".join(f"`{o}`" for o in info.get("overrides") or []) or "none") + "."]
    plateau = data.get("plateau")
    if plateau is None:
        lines += ["", "Whether the budget reached Base RL's plateau is not measured (no Base RL validation curve)."]
    else:
        at = plateau["at"]
        lines += ["", f"Budget against Base RL's plateau: its mean validation success at 50, 75 and 100% of the "
                  f"budget was {_num(at[50], 1)}%, {_num(at[75], 1)}%, {_num(at[100], 1)}%; it rose "
                  f"{_num(plateau['rise'], 1)} points over the last quarter, so "
                  + ("it had **levelled off** (a rise of at most "
                     f"{_num(plateau['threshold'], 0)} points)." if plateau["levelled"] else
                     f"it was **still rising** (more than {_num(plateau['threshold'], 0)} points): the budget is "
                     "short of Base RL's plateau, and the comparison is one of early learning.")]
    lines += ["", "The paper's hyperparameters (its Table I) against the runs' configs:", ""]
    lines += _table(["Parameter", "Config key", "Paper", "Here", "Same"],
                    [[r["name"], f"`{r['key']}`", f"{r['paper']:g}",
                      ", ".join(f"{v:g}" if isinstance(v, (int, float)) else str(v) for v in r["here"]) or "-",
                      "yes" if r["same"] else "no"] for r in data["table_i"]], "llrrl")
    lines += ["", "The values the paper does not give, and how each was chosen (every other value is the design's "
              "default, set without comparing runs; the test split is read only by each run's final evaluation, "
              "after its training; `docs/training.md` has the measurements):", ""]
    lines += _table(["Config key", "Here", "How it was chosen"],
                    [[f"`{c['key']}`", ", ".join(map(str, c["here"])) or "-", c["how"]] for c in data["choices"]],
                    "lrl")
    return lines + [""]


def _md_table_ii(exp: Experiment, data: dict) -> list[str]:
    t2: dict[str, dict[str, Stat]] = data["table_ii"]
    lines = ["## Table II: test performance", "",
             "Each method's final policy on the test split. Ours: mean ± std over seeds "
             f"[{BOOTSTRAP.level:.0%} bootstrap interval of the mean, {BOOTSTRAP.resamples} resamples]; "
             "paper: mean ± std over three runs (the paper reports no BARN score). "
             "Avg. Steps counts successful episodes only.", ""]
    header = ["Method", "Source"] + [f"{METRIC_NAMES[k]} {_arrow(k)}" for k in TABLE_II_METRICS]
    rows = []
    for m in exp.methods:
        if m in t2:
            ours = [_stat_cell(t2[m][k], DIGITS.get(k, 2), len(exp.seeds)) for k in TABLE_II_METRICS]
        else:
            ours = ["not run" if m in exp.missing_methods else "no finished run"] + ["-"] * (len(TABLE_II_METRICS) - 1)
        rows.append([f"**{method_label(m)}**", "here"] + ours)
        paper = []
        for k in TABLE_II_METRICS:
            if m in PAPER_TABLE_II and k in PAPER_TABLE_II[m]:
                mean, std = PAPER_TABLE_II[m][k]
                paper.append(f"{mean:.2f} ± {std:.2f}")
            else:
                paper.append(_num(paper_value(m, k)))
        if any(p != "-" for p in paper):
            rows.append(["", "paper"] + paper)
    return lines + _table(header, rows, "ll" + "r" * len(TABLE_II_METRICS)) + [""]


def _md_table_iii(exp: Experiment, data: dict) -> list[str]:
    lines = ["## Table III: ablations", "",
             "Test success and GCL's relative gain over each ablation, 100 (GCL / ablation − 1) %, as in the paper.", ""]
    rows = []
    for row in data["table_iii"]:
        is_gcl = row["method"] == "gcl"
        rows.append([method_label(row["method"]), _stat_cell(row["success"], 2, len(exp.seeds)) if row["success"] else
                     ("not run" if row["method"] in exp.missing_methods else "no finished run"),
                     "–" if is_gcl else _signed(row["gain"]),
                     _num(row["paper_success"]), "–" if is_gcl else _signed(row["paper_gain"])])
    return lines + _table(["Method", "Success here (%)", "Gain here (%)", "Success paper (%)", "Gain paper (%)"],
                          rows) + [""]


def _md_what_holds(data: dict) -> list[str]:
    claims: list[ClaimResult] = data["claims"]
    measured = [c for c in claims if c.verdict != "not measured"]
    lines = ["## What holds here", "",
             f"The paper's orderings, checked on the test results. A lead **holds** when its "
             f"{BOOTSTRAP.level:.0%} bootstrap interval over seeds lies above 0, **holds in the mean only** when the "
             f"mean leads but the interval reaches 0 (within seed-to-seed variation).", "",
             f"{sum(c.verdict == 'holds' for c in measured)} of {len(measured)} measured orderings hold, "
             f"{sum(c.verdict == 'holds in the mean only' for c in measured)} hold in the mean only, "
             f"{sum(c.verdict == 'does not hold' for c in measured)} do not hold"
             + (f"; {len(claims) - len(measured)} could not be measured." if len(measured) < len(claims) else "."), ""]
    lines += [_claim_line(c) for c in claims] + [""]
    lines += ["The paper's curriculum claim (Sec. V-C, Fig. 5: GCL's environments gain obstacles as training goes "
              "on), checked on the tasks each run gave its student (Curriculum progression, below):", "",
              _trend_claim_line(data["trend_claim"], data["curriculum_trend"]), ""]
    if data["ceiling"] is not None:
        lines += [data["ceiling"], ""]
    offsets = data["paper_offsets"]
    if offsets:
        lines += ["The absolute values are another matter: against the paper's Table II means, "
                  + "; ".join(f"{METRIC_NAMES[k]} is higher here for {o['higher']} and lower for {o['lower']} of "
                              f"{o['methods']} methods" for k, o in offsets.items())
                  + ". This simulator, its reward's scale and its episode limits are this project's "
                  "(`docs/simulation.md`), not the paper's, so the report compares the orderings, "
                  "not the values.", ""]
    return lines


def _md_image(figures: dict[str, str | None], key: str, alt: str) -> list[str]:
    return [f"![{alt}]({figures[key]})", ""] if figures.get(key) else ["(no data for this figure)", ""]


def _md_trend_table(trend: dict[str, dict[str, dict[str, Stat]]]) -> list[str]:
    if not trend:
        return []
    share = f"{TREND_SHARE:.0%}"
    header = ["Method"]
    for key, (name, _) in TASK_MEASURES.items():
        header += [f"{name}, first {share}", f"{name}, last {share}", f"{name}, change"]
    rows = []
    for m, per in trend.items():
        row = [method_label(m)]
        for key, (_, d) in TASK_MEASURES.items():
            if key in per:
                row += [_stat_cell(per[key]["first"], d, interval=False),
                        _stat_cell(per[key]["last"], d, interval=False), _stat_cell(per[key]["change"], d)]
            else:
                row += ["-", "-", "-"]
        rows.append(row)
    return [f"The tasks given in the first and the last {share} of each run's iterations (real and generated "
            "together; the density of every task given; the path of every task given for Base RL and Manual CL, "
            "of a sample of them for the teacher's methods), mean ± std over seeds; "
            "the change is last − first "
            f"[{BOOTSTRAP.level:.0%} bootstrap interval of its mean]:", "",
            *_table(header, rows, "l" + "r" * (len(header) - 1)), ""]


def _md_curves(figures: dict[str, str | None], trend: dict[str, dict[str, dict[str, Stat]]]) -> list[str]:
    return ["## Curriculum progression (paper Fig. 4)", "",
            "Mean shortest path length (m) of the tasks given to the student in each iteration (all of them for "
            "Base RL and Manual CL, a sample of them for the teacher's methods), a trailing mean over "
            f"{SMOOTH_FRACTION:.0%} of the run, against student env-steps; line: "
            "mean over seeds, band: ± one std.", "", *_md_image(figures, "curriculum", "curriculum progression"),
            *_md_trend_table(trend),
            "## Learning curves", "",
            "Validation success (%) against student env-steps; line: mean over seeds, band: ± one std.", "",
            *_md_image(figures, "learning_curves", "learning curves")]


def _md_learning_speed(data: dict) -> list[str]:
    speed = data["learning_speed"]
    lines = ["## Speed of learning", ""]
    if not speed["methods"]:
        return lines + ["No run logged a validation success.", ""]
    if not math.isfinite(speed["level"]):
        return lines + ["No method's validation success rose above 0: no common level to reach.", ""]
    lines += [f"Student env-steps until validation success first reached {_num(speed['level'], 1)}% "
              f"({LEARNING_SPEED_FRACTION:.0%} of the best method's final validation success), mean over the "
              "seeds that reached it; and the mean validation success at each share of the budget.", ""]
    rows = [[method_label(m), _steps(s["steps"].mean), f"{s['reached']} of {s['runs']}",
             *(_num(s["at"][p], 1) for p in SNAPSHOT_PERCENTS)] for m, s in speed["methods"].items()]
    return lines + _table(["Method", "Env-steps to level", "Seeds reaching it",
                           *(f"Val. success at {p}%" for p in SNAPSHOT_PERCENTS)], rows) + [""]


def _md_environments(data: dict, figures: dict[str, str | None]) -> list[str]:
    env = data["environments"]
    lines = ["## Environments GCL generated (paper Fig. 5)", ""]
    if env is None:
        return lines + ["(no data for this figure: no GCL run has task snapshots, media/tasks_<pct>.npz)", ""]
    shares = ", ".join(f"{p}%" for p in env["rows"])
    detail = "; ".join(f"{p}%: mean path {_num(r['path_length'], 2)} m, density {_num(r['density'], 3)}"
                       for p, r in env["rows"].items())
    return lines + [f"Tasks {method_label(env['method'])} (seed {env['seed']}) was training on at {shares} of "
                    f"training, with their shortest paths: {detail}.", "",
                    *_md_image(figures, "environments", "tasks GCL generated")]


def _md_difficulty(data: dict, figures: dict[str, str | None]) -> list[str]:
    diff: dict[str, dict[str, Stat]] = data["by_difficulty"]
    lines = ["## Per-difficulty breakdown", ""]
    if not diff:
        return lines + ["The test maps carry no fill probability (imported worlds): no breakdown.", ""]
    ps = sorted({p for per in diff.values() for p in per}, key=float)
    lines += ["Test success (%) by the generator's fill probability p (BARN's difficulty: denser maps "
              "to the right), mean ± std over seeds.", ""]
    lines += _table(["Method", *(f"p = {p}" for p in ps)],
                    [[method_label(m), *(_stat_cell(per.get(p), interval=False) for p in ps)]
                     for m, per in diff.items()]) + [""]
    return lines + _md_image(figures, "difficulty", "test success by difficulty")


def _md_hardware(exp: Experiment, data: dict) -> list[str]:
    prov, runs = data["provenance"], exp.all_runs()
    libraries = ", ".join(f"{k} {', '.join(map(str, _unique(r.meta.get(k) for r in runs)))}"
                          for k in ("gcl", "python", "torch", "torchrl", "tensordict") if any(r.meta.get(k) for r in runs))
    total_train = sum(b["method_wall_s"] for b in data["budget"].values() if math.isfinite(b["method_wall_s"]))
    lines = ["## Hardware, commit, commands, wall time", "",
             f"- Devices: {', '.join(map(str, prov['devices'])) or 'not recorded'}",
             f"- Hosts: {', '.join(map(str, prov['hosts'])) or 'not recorded'}",
             f"- Commit: {', '.join(prov['commits']) or 'not recorded'}"
             + (" (some runs from a dirty working tree)" if prov["dirty"] else ""),
             f"- Libraries: {libraries or 'not recorded'}",
             f"- Training wall time summed over methods (`perf/wall_time_s`; the seeds of a method that trained "
             f"as one batch count once): {_num(total_train / 60, 1)} min", ""]
    commands = [c for c in exp.info.get("commands") or [] if isinstance(c, dict)]
    if not commands:
        return lines + ["No commands recorded (no `experiment.json`).", ""]
    total = sum(float(c.get("wall_s") or 0.0) for c in commands)
    lines += [f"{len(commands)} command(s), {_num(total / 60, 1)} min of wall time in all"
              + (" (methods that trained side by side, `--workers` > 1, shared the device, so their runs' "
                 "wall times overlap and sum to more than the commands')"
                 if any(int(c.get("workers") or 1) > 1 for c in commands) else "") + ":", ""]
    return lines + _table(["#", "Command", "Start", "Wall time (s)", "Workers", "Device", "Ended", "Finished"],
                          [[str(i + 1), f"`{shlex.join(str(a) for a in c.get('argv') or [])}`",
                            str(c.get("started", "-")), _num(c.get("wall_s"), 1), str(c.get("workers") or 1),
                            str(c.get("device", "-")), str(c.get("status", "-")),
                            ", ".join(method_label(m) for m in c.get("finished") or []) or "-"]
                           for i, c in enumerate(commands)], "rllrrlll") + [""] + _md_command_incidents(commands)


def _md_command_incidents(commands: list[dict]) -> list[str]:
    """What went wrong in the experiment's commands: the methods that failed in a command (its error) and the
    unfinished runs a later command set aside and trained again from the start (none: no lines)."""
    items = []
    for i, c in enumerate(commands):
        for method, error in (c.get("failed") or {}).items():
            items.append(f"- Command {i + 1}: {method_label(method)} failed: {error}")
        for method, where in (c.get("set_aside") or {}).items():
            items.append(f"- Command {i + 1}: {method_label(method)}'s unfinished run (no checkpoint to resume "
                         f"from) was moved to `{where}` and trained again from the start; its results are that "
                         "second run's")
    return ["What went wrong on the way:", "", *items, ""] if items else []


def render_markdown(exp: Experiment, data: dict, figures: dict[str, str | None], title: str) -> str:
    """The report's markdown from :func:`compute_report`'s ``data`` and the figures' relative links."""
    return "\n".join([*_md_header(exp, data, title), *_md_protocol(exp, data), *_md_table_ii(exp, data),
                      *_md_table_iii(exp, data), *_md_what_holds(data),
                      *_md_curves(figures, data["curriculum_trend"]), *_md_learning_speed(data),
                      *_md_environments(data, figures), *_md_difficulty(data, figures), *_md_hardware(exp, data)])


def ceiling_note(exp: Experiment, data: dict, threshold: float = CEILING_SUCCESS) -> str | None:
    """A paragraph when Base RL's mean test success is at least ``threshold`` %: where the methods still
    differ (the densest maps' success and the env-steps to the common validation level), else None."""
    base = data["table_ii"].get("base_rl", {}).get("success_rate")
    if base is None or not base.n or base.mean < threshold:
        return None
    text = (f"**Base RL is near the ceiling here:** {base.mean:.2f}% test success (≥ {threshold:.0f}%), so the "
            "test maps leave little room for a curriculum to help on average. Where the methods still differ:")
    diff = data["by_difficulty"]
    if diff:
        dense = max((p for per in diff.values() for p in per), key=float)
        text += (f" on the densest maps (p = {dense}, Per-difficulty breakdown) test success is "
                 + ", ".join(f"{method_label(m)} {per[dense].mean:.1f}%" for m, per in diff.items() if dense in per)
                 + ";")
    speed = data["learning_speed"]
    if speed["methods"] and math.isfinite(speed["level"]):
        text += (f" to reach {speed['level']:.1f}% validation success (Speed of learning) the students needed "
                 + ", ".join(f"{method_label(m)} {_steps(s['steps'].mean)}"
                             + (f" ({s['reached']} of {s['runs']} seeds)" if s["reached"] < s["runs"] else "")
                             for m, s in speed["methods"].items()) + " student env-steps.")
    return text


def plateau_check(data: dict, method: str = "base_rl", threshold: float = PLATEAU_RISE) -> dict | None:
    """Whether the budget reached ``method``'s plateau: its mean validation success at 50, 75 and 100% of
    the budget (``learning_speed``'s ``at``), the ``rise`` over the last quarter (points), and ``levelled``
    (``rise <= threshold``). ``None`` without its validation curve."""
    speed = data["learning_speed"]["methods"].get(method)
    if speed is None or not all(math.isfinite(speed["at"].get(p, math.nan)) for p in (50, 75, 100)):
        return None
    at = {p: speed["at"][p] for p in (50, 75, 100)}
    rise = at[100] - at[75]
    return {"method": method, "at": at, "rise": rise, "threshold": threshold, "levelled": bool(rise <= threshold)}


def compute_report(exp: Experiment) -> dict:
    """Every number of the report: ``table_ii``, ``table_iii``, ``claims``, ``by_difficulty``,
    ``learning_speed``, ``budget``, ``config_differences``, ``provenance``, ``table_i``, ``choices``,
    ``curriculum_trend``, ``trend_claim``, ``paper_offsets``, ``ceiling``, ``plateau``."""
    data = {
        "table_ii": table_ii(exp), "table_iii": table_iii(exp),
        "claims": [check_claim(exp, c) for c in PAPER_CLAIMS],
        "by_difficulty": by_difficulty(exp), "learning_speed": learning_speed(exp),
        "budget": budget(exp), "config_differences": config_differences(exp), "provenance": provenance(exp),
        "table_i": paper_hyperparameters(exp), "choices": protocol_choices(exp),
        "curriculum_trend": curriculum_trend(exp),
    }
    data["trend_claim"] = check_trend_claim(data["curriculum_trend"])
    data["paper_offsets"] = paper_offsets(data["table_ii"])
    data["ceiling"] = ceiling_note(exp, data)
    data["plateau"] = plateau_check(data)
    return data


def _jsonable(obj):
    if isinstance(obj, (Stat, ClaimResult)):
        return obj.to_dict()
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_report(experiment: str | Path | Experiment, out: str | Path | None = None, name: str = "results",
                 title: str | None = None) -> Path:
    """Write the report of an experiment directory; returns the markdown's path.

    Args:
        experiment: the experiment directory (or one already loaded).
        out: the folder the report goes to (created), default ``<experiment>/report``.
        name: ``<out>/<name>.md``, ``<out>/<name>.json`` and the figures ``<out>/<name>/{curriculum,
            learning_curves,environments,difficulty}.png``, linked as ``<name>/<figure>.png``.
        title: the markdown's heading (default :data:`REPORT_TITLE`).
    """
    exp = experiment if isinstance(experiment, Experiment) else load_experiment(experiment)
    title = title or REPORT_TITLE
    if not name or "/" in name or name in (".", ".."):
        raise UserError(f"report: --name must be a plain file name, got {name!r}")
    out = Path(out) if out is not None else exp.root / "report"
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a directory")
    fig_dir = out / name
    fig_dir.mkdir(parents=True, exist_ok=True)
    data = compute_report(exp)
    note = "gcl report of: " + figure_note(data["provenance"])
    figures: dict[str, Path | None] = {
        "curriculum": draw_curves(exp, "curriculum/task_path_length", "shortest path length of tasks (m)",
                                  fig_dir / "curriculum.png", note, SMOOTH_FRACTION),
        "learning_curves": draw_curves(exp, "val/success_rate", "validation success (%)",
                                       fig_dir / "learning_curves.png", note),
        "difficulty": draw_difficulty(exp, data["by_difficulty"], fig_dir / "difficulty.png", note),
    }
    env = None
    for r in exp.runs.get("gcl", []):  # the lowest seed with snapshots
        env = draw_environments(r, fig_dir / "environments.png", note)
        if env is not None:
            env = {**env, "method": r.method, "seed": r.seed}
            break
    figures["environments"] = env["path"] if env else None
    data["environments"] = env
    links = {k: (f"{name}/{p.name}" if p is not None else None) for k, p in figures.items()}
    md = out / f"{name}.md"
    write_text_atomic(md, render_markdown(exp, data, links, title) + "\n")
    summary = {"experiment": str(exp.root), "methods": exp.methods, "seeds": exp.seeds,
               "missing_methods": exp.missing_methods, "missing_runs": exp.missing_runs,
               "figures": links, **{k: v for k, v in data.items()}}
    write_text_atomic(out / f"{name}.json", json.dumps(_jsonable(summary), indent=2) + "\n")
    return md
