"""The paper's experiment: every method, several seeds, one directory; resumable over several commands.

``gcl experiment paper`` (:mod:`gcl.cli.experiment`) calls :func:`run_experiment`. It trains each
method of :data:`EXPERIMENTS` ``["paper"]`` (the seven of ``configs/method``) with every seed; each
run ends with its test-split evaluation (the trainer's final test, ``eval/test.json``). Layout::

    EXP/experiment.json        what the experiment is and every command that worked on it
    EXP/<method>/s<seed>/      ordinary run directories (gcl.runs: config.yaml, metrics.csv,
                               checkpoints/last.pt, eval/test.json, media/ ...)
    EXP/incomplete/<method>_<date>_<time>/
                               a method's runs set aside because a command ended before their
                               first checkpoint (nothing to resume from); the method starts again

``experiment.json``::

    name, methods, seeds, preset, overrides    the experiment (a later command must give the same)
    created                                    ISO time of the first command
    git                                        {"commit", "dirty"} at creation (gcl.runs.git_info)
    protocol                                   what every method gets alike: iterations, student
                                               envs, frames_per_env, student_env_steps per run
    commands                                   one entry per command, appended when it starts and
                                               rewritten as it goes: argv, started (ISO), wall_s,
                                               device, git, status (running | done | time limit |
                                               signal | error), trained (started new), resumed,
                                               skipped (finished before), finished (by this command),
                                               remaining (unfinished after it), set_aside, method_wall_s

The protocol: every method is composed from the same overrides, ``preset=<P>``, the user's
``key=value`` overrides, ``method=<m>``, and nothing else differs (:func:`check_protocol` compares
the composed configs without their ``method`` block), so every method gets the same
``trainer.iterations`` and hence the same student env-steps. ``trainer.time_budget_s`` is
``null`` (a wall-time budget would give a faster method more steps). W&B: ``logger.group`` is the
experiment directory's name; the trainer gives each run the method as job type and the tags
``<method>``, ``seed=<s>``.

A command may stop early (``deadline``: after it, training stops at the next iteration
boundary with a checkpoint; no method starts after it). Running the same command again skips
the finished methods (every seed has ``eval/test.json``), resumes the interrupted ones (from
their checkpoints) and starts the rest.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
import re
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from gcl.errors import UserError
from gcl.runs import RunDir, git_info, write_text_atomic

#: the methods of ``configs/method``, in the paper's order (Table II, then Table III's ablations)
METHODS = ("gcl", "base_rl", "manual_cl", "clutr", "gcl_wo_real", "gcl_wo_task", "gcl_wo_perf")
#: experiments by name: the methods each trains
EXPERIMENTS: dict[str, tuple[str, ...]] = {"paper": METHODS}
EXPERIMENT_FILE = "experiment.json"
#: override keys the experiment sets itself (or that would break its protocol)
RESERVED_KEYS = ("method", "seed", "seeds", "run_dir", "runs_root", "resume", "preset", "logger.group",
                 "trainer.time_budget_s", "trainer.final_test")
#: the top-level entries of ``experiment.json`` a later command must match
IDENTITY = ("name", "methods", "seeds", "preset", "overrides")


@dataclasses.dataclass(frozen=True)
class ExperimentSpec:
    """What an experiment is; :func:`make_spec` builds a checked one.

    Attributes:
        name: the experiment (a key of :data:`EXPERIMENTS`).
        methods: the config names of ``configs/method`` it trains, in order.
        seeds: the seeds of every method.
        preset: the preset (``auto`` resolved: ``fast`` or ``smoke``).
        overrides: the user's Hydra overrides (``key=value``), the same for every method.
    """

    name: str
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    preset: str
    overrides: tuple[str, ...] = ()

    def identity(self) -> dict[str, Any]:
        """The entries of ``experiment.json`` that say what the experiment is (JSON types)."""
        return {"name": self.name, "methods": list(self.methods), "seeds": list(self.seeds),
                "preset": self.preset, "overrides": list(self.overrides)}

    def method_overrides(self, method: str, group: str) -> list[str]:
        """The Hydra overrides of every seed of ``method`` (W&B group ``group``), before seeds and run_dir."""
        return [f"preset={self.preset}", *self.overrides, "trainer.time_budget_s=null", f"method={method}",
                f"logger.group={group}"]


def make_spec(name: str = "paper", seeds: Sequence[int] = tuple(range(5)), methods: Sequence[str] | None = None,
              preset: str = "auto", overrides: Sequence[str] = ()) -> ExperimentSpec:
    """A checked :class:`ExperimentSpec` (``preset="auto"`` resolved now); bad input raises :class:`UserError`."""
    from gcl.config import auto_preset

    if name not in EXPERIMENTS:
        raise UserError(f"experiment: unknown experiment {name!r} (known: {', '.join(EXPERIMENTS)})")
    methods = tuple(EXPERIMENTS[name] if methods is None else methods)
    unknown = [m for m in methods if m not in EXPERIMENTS[name]]
    if unknown or not methods or len(set(methods)) != len(methods):
        raise UserError(f"experiment: --methods must name distinct methods of {', '.join(EXPERIMENTS[name])}; "
                        f"got {', '.join(methods) or 'none'}")
    seeds = tuple(int(s) for s in seeds)
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise UserError(f"experiment: the seeds must be distinct integers >= 0; got {list(seeds)}")
    for override in overrides:
        key = override.split("=", 1)[0].lstrip("+~")
        if "=" not in override:
            raise UserError(f"experiment: {override!r} is not a key=value override")
        if key in RESERVED_KEYS:
            raise UserError(f"experiment: {key}= is set by the experiment itself, not by an override "
                            f"(--seeds/--seed-list, --preset, --methods, --out choose those)")
    return ExperimentSpec(name, methods, seeds, auto_preset() if preset == "auto" else preset, tuple(overrides))


def run_path(exp_dir: str | os.PathLike, method: str, seed: int) -> Path:
    """``EXP/<method>/s<seed>``: the run directory of one seed of one method."""
    return Path(exp_dir) / method / f"s{seed}"


def is_finished(run: str | os.PathLike) -> bool:
    """A run has finished when its final test is written (``eval/test.json``)."""
    return (RunDir(run).eval_dir / "test.json").is_file()


def method_state(exp_dir: str | os.PathLike, method: str, seeds: Sequence[int]) -> str:
    """Where ``method`` stands in ``exp_dir``.

    ``finished``: every seed's final test is written; ``new``: nothing of it exists;
    ``incomplete``: it was started but a seed's run has neither a checkpoint nor a final test
    (or no seed's run exists), so nothing can be resumed; ``interrupted``: otherwise (resumable).
    """
    root = Path(exp_dir) / method
    runs = [RunDir(run_path(exp_dir, method, s)) for s in seeds]
    if all(is_finished(r.root) for r in runs):
        return "finished"
    if not root.exists():
        return "new"
    started = [r for r in runs if r.root.exists()]
    if not started or any(not r.checkpoint.is_file() and not is_finished(r.root) for r in started):
        return "incomplete"
    return "interrupted"


def run_order(path: str | os.PathLike) -> tuple[int, str]:
    """Sort key of run directories: ``s<seed>`` by seed (``s2`` before ``s10``), then other names."""
    path = Path(path)
    match = re.fullmatch(r"s(\d+)", path.name)
    return (int(match.group(1)), "") if match else (sys.maxsize, path.name)


def experiment_runs(exp_dir: str | os.PathLike) -> dict[str, list[RunDir]]:
    """The run directories of an experiment by method, in ``experiment.json``'s method order and seed order.

    Every method listed there with at least one run directory (``config.yaml``) appears; runs of
    unfinished methods are included (:func:`is_finished` tells them apart).
    """
    exp_dir = Path(exp_dir)
    record = load_record(exp_dir)
    if record is None:
        raise UserError(f"{exp_dir}: not an experiment directory (no {EXPERIMENT_FILE})")
    runs = {}
    for method in record["methods"]:
        found = sorted((p.parent for p in (exp_dir / method).glob("*/config.yaml")), key=run_order)
        if found:
            runs[method] = [RunDir(p) for p in found]
    return runs


def aggregate(summaries: Sequence[Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Mean and sample standard deviation (n - 1) of each metric over runs, skipping undefined (NaN) values.

    Returns ``{key: {"mean", "std", "n"}}`` for every key of the first summary; ``std`` is NaN
    with fewer than two defined values, ``mean`` with none.
    """
    out = {}
    for key in summaries[0] if summaries else ():
        values = [float(s[key]) for s in summaries if s.get(key) is not None and not math.isnan(float(s[key]))]
        n = len(values)
        mean = sum(values) / n if n else math.nan
        std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else math.nan
        out[key] = {"mean": mean, "std": std, "n": n}
    return out


# -------------------------------------------------------------------- the record
def load_record(exp_dir: str | os.PathLike) -> dict[str, Any] | None:
    """``EXP/experiment.json``, or ``None`` when there is none; an unreadable one raises :class:`UserError`."""
    path = Path(exp_dir) / EXPERIMENT_FILE
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: cannot read the experiment record ({exc})") from None
    if not isinstance(record, dict) or any(k not in record for k in (*IDENTITY, "commands")):
        raise UserError(f"{path}: not a gcl experiment record (it needs {', '.join((*IDENTITY, 'commands'))})")
    return record


def _save_record(exp_dir: Path, record: Mapping[str, Any]) -> None:
    write_text_atomic(exp_dir / EXPERIMENT_FILE, json.dumps(record, indent=2) + "\n")


def _open_experiment(spec: ExperimentSpec, exp_dir: Path, protocol: Mapping[str, Any]) -> dict[str, Any]:
    """The record of ``exp_dir``, checked against ``spec`` and ``protocol``; a new directory gets a new record."""
    record = load_record(exp_dir)
    if record is not None:
        theirs = {k: record[k] for k in IDENTITY}
        ours = spec.identity()
        diff = [k for k in IDENTITY if theirs[k] != ours[k]]
        if diff:
            raise UserError(f"{exp_dir} holds another experiment ("
                            + "; ".join(f"{k}: {theirs[k]} there, {ours[k]} in this command" for k in diff)
                            + "); give the same settings to continue it, or another --out")
        if record.get("protocol") != dict(protocol):
            raise UserError(f"{exp_dir}: its methods were started with {record.get('protocol')}, the same settings "
                            f"give {dict(protocol)} now (the presets or defaults changed); its remaining methods "
                            f"would not get the same budget: start it again in another --out")
        return record
    if exp_dir.exists() and any(exp_dir.iterdir()):
        raise UserError(f"{exp_dir}: not empty and not an experiment directory (no {EXPERIMENT_FILE}); "
                        f"give another --out")
    record = {**spec.identity(), "created": _dt.datetime.now().isoformat(timespec="seconds"), "git": _git(),
              "protocol": dict(protocol), "commands": []}
    exp_dir.mkdir(parents=True, exist_ok=True)
    _save_record(exp_dir, record)
    return record


def _git() -> dict[str, Any]:
    """The commit gcl runs from (:func:`gcl.runs.git_info` of its checkout; ``None`` entries when installed)."""
    from gcl.resources import checkout_root

    repo = checkout_root()
    return git_info(repo) if repo is not None else {"commit": None, "dirty": None}


def device_name() -> str:
    """The CUDA device's name (``torch.cuda.get_device_name``), or ``cpu``."""
    import torch

    return torch.cuda.get_device_name() if torch.cuda.is_available() else "cpu"


# ------------------------------------------------------------------ the protocol
def check_protocol(spec: ExperimentSpec, group: str) -> dict[str, Any]:
    """Compose and validate every method's config (a bad override raises here, before anything is
    written) and check that they differ in their ``method`` block only. Returns the protocol entry
    of ``experiment.json``."""
    from gcl.config import compose, to_dict, validate

    common, first = None, None
    for method in spec.methods:
        cfg = validate(compose([*spec.method_overrides(method, group), f"seed={spec.seeds[0]}"]))
        rest = {k: v for k, v in to_dict(cfg).items() if k != "method"}
        if common is None:
            common, first = rest, cfg
        elif rest != common:
            keys = sorted(k for k in rest if rest[k] != common[k])
            raise UserError(f"experiment: method {method} changes {', '.join(keys)} beside its method block; "
                            f"every method must share the rest of the config")
    tcfg = first.trainer
    return {"iterations": tcfg.iterations, "student_envs": first.env.num_envs, "frames_per_env": tcfg.frames_per_env,
            "student_env_steps": tcfg.iterations * first.env.num_envs * tcfg.frames_per_env}


# ---------------------------------------------------------------- the training
def _deadline_passed(deadline: float | None) -> bool:
    return deadline is not None and time.monotonic() >= deadline


def method_trainer(method_dir: Path, overrides: list[str], seeds: Sequence[int]):
    """The trainer of every seed of one method (``seeds=[...]``: one process, a run directory per seed at
    ``method_dir/s<seed>``): new into ``method_dir``, or resumed from it (``resume=method_dir``)."""
    from gcl.config import compose
    from gcl.trainer import Trainer

    if method_dir.exists():
        return Trainer(compose([f"resume={method_dir}"]))
    return Trainer(compose([*overrides, f"seeds=[{','.join(str(s) for s in seeds)}]", f"run_dir={method_dir}"]))


# ------------------------------------------------------------------ the command
def run_experiment(spec: ExperimentSpec, exp_dir: str | os.PathLike, *, deadline: float | None = None,
                   argv: Sequence[str] | None = None, start: float | None = None,
                   echo: Callable[[str], None] = print) -> dict[str, Any]:
    """One command's work on the experiment ``spec`` in ``exp_dir``; returns its ``commands`` entry.

    Checks the spec (every method's config, :func:`check_protocol`) and ``exp_dir``'s record
    before writing anything, appends this command to the record, then for each method in
    order: skips it when finished, resumes it when interrupted, else starts it (a method
    ``incomplete`` is first moved to ``EXP/incomplete/``). After ``deadline`` (a
    ``time.monotonic()`` value) no method starts and the one training stops at its next
    iteration boundary with a checkpoint. SIGINT/SIGTERM stop the same way; the entry's
    ``status`` is then ``signal`` and ``signal`` its number.

    Args:
        spec: the experiment (:func:`make_spec`).
        exp_dir: its directory (created if absent; a non-empty directory must hold its record).
        deadline: when to stop, or ``None``.
        argv: the command line stored in the record (default ``sys.argv``).
        start: the ``time.monotonic()`` value the command started at (its ``wall_s`` counts from
            there; default: now).
        echo: where the progress lines go.
    """
    exp_dir = Path(exp_dir)
    clock = time.monotonic() if start is None else start
    started = (_dt.datetime.now() - _dt.timedelta(seconds=time.monotonic() - clock)).isoformat(timespec="seconds")
    group = exp_dir.resolve().name
    protocol = check_protocol(spec, group)
    record = _open_experiment(spec, exp_dir, protocol)
    entry: dict[str, Any] = {
        "argv": list(sys.argv if argv is None else argv), "started": started, "wall_s": 0.0,
        "device": device_name(), "git": _git(),
        "status": "running", "trained": [], "resumed": [], "skipped": [], "finished": [], "remaining": [],
        "set_aside": {}, "method_wall_s": {},
    }
    record["commands"].append(entry)

    def save(status: str | None = None) -> None:
        entry["wall_s"] = round(time.monotonic() - clock, 3)
        entry["remaining"] = [m for m in spec.methods if method_state(exp_dir, m, spec.seeds) != "finished"]
        if status is not None:
            entry["status"] = status
        _save_record(exp_dir, record)

    save()
    stop: dict[str, int] = {}

    def on_signal(signum, frame) -> None:  # between trainings; the trainer's own handlers take over while it trains
        if "signal" in stop:  # a second signal: stop now
            raise KeyboardInterrupt
        stop["signal"] = signum
        echo(f"gcl: got {signal.Signals(signum).name}; stopping before the next method's training")

    handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    echo(f"experiment {spec.name}: {exp_dir} ({len(spec.methods)} methods x {len(spec.seeds)} seeds "
         f"{list(spec.seeds)}, preset {spec.preset}, {protocol['student_env_steps']} student env-steps a run)")
    status = "done"
    try:
        for i, method in enumerate(spec.methods, 1):
            state = method_state(exp_dir, method, spec.seeds)
            label = f"[{i}/{len(spec.methods)}] {method}"
            if state == "finished":
                entry["skipped"].append(method)
                echo(f"{label}: finished before, skipped")
                continue
            if "signal" in stop or (_deadline_passed(deadline) and (entry["trained"] or entry["resumed"])):
                status = "signal" if "signal" in stop else "time limit"
                break
            if state == "incomplete":
                aside = exp_dir / "incomplete" / f"{method}_{_dt.datetime.now():%Y%m%d_%H%M%S}"
                aside.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(str(exp_dir / method), str(aside))
                entry["set_aside"][method] = str(aside.relative_to(exp_dir))
                echo(f"{label}: started before without a checkpoint to resume from; moved to {aside}, starting again")
                state = "new"
            entry["trained" if state == "new" else "resumed"].append(method)
            save()
            echo(f"{label}: {'training' if state == 'new' else 'resuming'} seeds {list(spec.seeds)}")
            start = time.monotonic()
            trainer = method_trainer(exp_dir / method, spec.method_overrides(method, group), spec.seeds)
            try:
                if "signal" not in stop:  # one that came while the trainer was being built
                    trainer.train(deadline=deadline)
            finally:
                trainer.close()
            entry["method_wall_s"][method] = round(entry["method_wall_s"].get(method, 0.0)
                                                   + time.monotonic() - start, 3)
            done = method_state(exp_dir, method, spec.seeds) == "finished"
            if done:
                entry["finished"].append(method)
            echo(f"{label}: {'finished' if done else 'stopped with a checkpoint'} "
                 f"({time.monotonic() - start:.1f} s)")
            if trainer._stop_signal is not None:
                stop.setdefault("signal", int(trainer._stop_signal))
            save()
            if "signal" in stop:
                status = "signal"
                break
            if not done:  # stopped at the deadline
                status = "time limit"
                break
    except BaseException:
        save("error")
        raise
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    if "signal" in stop:
        entry["signal"] = stop["signal"]
    save(status)
    remaining = entry["remaining"]
    if remaining:
        echo(f"{len(spec.methods) - len(remaining)}/{len(spec.methods)} methods finished; remaining: "
             f"{', '.join(remaining)} (run the same command again to continue)")
    else:
        echo(f"all {len(spec.methods)} methods finished ({len(record['commands'])} commands, "
             f"{sum(c['wall_s'] for c in record['commands']):.1f} s in all)")
    return entry
