"""The paper's experiment: every method, several seeds, one directory; resumable over several commands.

``gcl experiment paper`` (:mod:`gcl.cli.experiment`) calls :func:`run_experiment`. It trains each
method of :data:`EXPERIMENTS` ``["paper"]`` (the seven of ``configs/method``) with every seed; each
run ends with its test-split evaluation (the trainer's final test, ``eval/test.json``). Layout::

    EXP/experiment.json        what the experiment is and every command that worked on it
    EXP/<method>/s<seed>/      ordinary run directories (gcl.runs: config.yaml, metrics.csv,
                               checkpoints/last.pt, eval/test.json, media/ ...)
    EXP/logs/<method>.log      a method's output when it trained in a worker process (--workers > 1)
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
                                               device, git, workers, status (running | done | time limit |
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
boundary with a checkpoint; no method starts after it). With ``workers`` > 1 up to that many
methods train at once, each in a spawned process of its own on the same device, which overlaps
one method's host work (curriculum, evaluation, compilation) with another's GPU work; what
each method computes does not depend on it. Running the same command again skips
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
    return git_info(repo)


def device_name() -> str:
    """The CUDA device's name (``torch.cuda.get_device_name``), or ``cpu``."""
    import torch

    return torch.cuda.get_device_name() if torch.cuda.is_available() else "cpu"


# ------------------------------------------------------------------ the protocol
def method_configs(spec: ExperimentSpec, group: str) -> dict[str, Any]:
    """Every method's composed and validated config (its first seed's; a bad override raises here, before
    anything is written), by method in ``spec.methods``'s order."""
    from gcl.config import compose, validate

    return {m: validate(compose([*spec.method_overrides(m, group), f"seed={spec.seeds[0]}"])) for m in spec.methods}


def check_protocol(configs: Mapping[str, Any]) -> dict[str, Any]:
    """Check that the methods' configs (:func:`method_configs`) differ in their ``method`` block only.
    Returns the protocol entry of ``experiment.json``."""
    from gcl.config import to_dict

    common, first = None, None
    for method, cfg in configs.items():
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


def launch_order(configs: Mapping[str, Any], workers: int) -> list[str]:
    """The order methods start in: that of ``configs`` (:func:`method_configs`); with ``workers`` > 1 the
    methods with an antagonist first (they train two agents, about twice the GPU work), so the cheaper
    ones fill the last workers' time instead of one expensive method training alone at the end. What
    each method computes does not depend on it."""
    if workers == 1:
        return list(configs)
    return sorted(configs, key=lambda m: not configs[m].method.antagonist)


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


def train_method(method_dir: Path, overrides: list[str], seeds: Sequence[int], deadline: float | None,
                 cancelled: Callable[[], bool] = lambda: False) -> int | None:
    """Train (or resume) one method's seeds until they finish or ``deadline``; the signal that stopped it, if any.

    ``cancelled()`` is asked once the trainer is built (a signal that came meanwhile): then it does not train.
    """
    trainer = method_trainer(method_dir, overrides, seeds)
    try:
        if not cancelled():
            trainer.train(deadline=deadline)
    finally:
        trainer.close()
    return trainer._stop_signal


def log_path(exp_dir: str | os.PathLike, method: str) -> Path:
    """``EXP/logs/<method>.log``: the output of a method trained in a worker process (``workers > 1``)."""
    return Path(exp_dir) / "logs" / f"{method}.log"


def _worker_main(method_dir: str, overrides: list[str], seeds: list[int], deadline: float | None, log: str) -> None:
    """A worker process's work (``multiprocessing`` spawn target): one method, its output appended to ``log``.

    It exits 0 when the method finished or stopped at ``deadline``, ``128 + signal`` when a signal
    stopped it (its checkpoint is saved), 1 on an error (the traceback ends the log). It dies with
    the experiment's process on Linux (``PR_SET_PDEATHSIG``: SIGTERM, which checkpoints at the next
    iteration boundary).
    """
    if sys.platform.startswith("linux"):  # elsewhere an orphaned worker trains on until its deadline
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    os.setpgrp()  # a terminal's Ctrl-C reaches the experiment's process, which passes it on once
    early: list[int] = []  # a signal while the trainer is being built (its own handlers take over in train)
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda signum, frame: early.append(signum))
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)  # the process's own and its libraries' output (JAX, CUDA) go to the log too
    os.dup2(fd, 2)
    os.close(fd)
    # never closed: an error's traceback (printed by multiprocessing after this returns) still reaches the log
    sys.stdout = open(1, "w", buffering=1, closefd=False, errors="backslashreplace")
    sys.stderr = open(2, "w", buffering=1, closefd=False, errors="backslashreplace")
    stopped = train_method(Path(method_dir), overrides, seeds, deadline, cancelled=lambda: bool(early))
    stopped = early[0] if early else stopped
    sys.exit(0 if stopped is None else 128 + int(stopped))


_EXCEPTION_LINE = re.compile(r"^[A-Za-z_][\w.]*(Error|Exception|Interrupt|Exit)\b(:|$)")


def error_line(lines: list[str]) -> str | None:
    """The line of a failed worker's output that names its error: the last exception line of a traceback
    (``torch.AcceleratorError: CUDA error: ...``; the hints that follow it are skipped), else the last line."""
    for line in reversed(lines):
        if _EXCEPTION_LINE.match(line.strip()):
            return line.strip()
    return lines[-1].strip() if lines else None


class _MethodJob:
    """One method's training: in this process (``workers == 1``; done when constructed) or in a spawned worker."""

    def __init__(self, exp_dir: Path, method: str, overrides: list[str], seeds: Sequence[int],
                 deadline: float | None, in_worker: bool, cancelled: Callable[[], bool]):
        self.method, self.start = method, time.monotonic()
        self.stop_signal: int | None = None
        self.process = None
        if not in_worker:
            self.stop_signal = train_method(exp_dir / method, overrides, seeds, deadline, cancelled)
            self.end = time.monotonic()
            return
        import multiprocessing

        log = log_path(exp_dir, method)
        log.parent.mkdir(parents=True, exist_ok=True)
        self.log = log
        self.process = multiprocessing.get_context("spawn").Process(
            target=_worker_main, args=(str(exp_dir / method), list(overrides), list(seeds), deadline, str(log)),
            name=f"gcl-{method}")
        self.process.start()

    def done(self) -> bool:
        return self.process is None or not self.process.is_alive()

    def collect(self) -> None:
        """After :meth:`done`: the stop signal from the worker's exit status; a failed worker raises :class:`UserError`."""
        if self.process is None:
            return
        self.process.join()
        self.end = time.monotonic()
        code = self.process.exitcode
        if code is not None and (code > 128 or code < 0):  # stopped by a signal (negative: killed by it)
            self.stop_signal = code - 128 if code > 128 else -code
        elif code != 0:
            lines = self.log.read_text(errors="replace").strip().splitlines() if self.log.is_file() else []
            raise UserError(f"experiment: method {self.method} failed in its worker (exit status {code}): "
                            f"{error_line(lines) or 'no output'}; its output is in {self.log}")

    def send_signal(self, signum: int) -> None:
        if self.process is not None and self.process.is_alive():
            os.kill(self.process.pid, signum)


def _wait_any(jobs: Sequence[_MethodJob]) -> list[_MethodJob]:
    """Block until at least one of ``jobs`` is done; the done ones."""
    from multiprocessing.connection import wait

    while True:
        done = [j for j in jobs if j.done()]
        if done:
            return done
        wait([j.process.sentinel for j in jobs], timeout=1.0)


# ------------------------------------------------------------------ the command
def run_experiment(spec: ExperimentSpec, exp_dir: str | os.PathLike, *, deadline: float | None = None,
                   argv: Sequence[str] | None = None, start: float | None = None, workers: int = 1,
                   echo: Callable[[str], None] = print) -> dict[str, Any]:
    """One command's work on the experiment ``spec`` in ``exp_dir``; returns its ``commands`` entry.

    Checks the spec (every method's config, :func:`check_protocol`) and ``exp_dir``'s record
    before writing anything, appends this command to the record, then for each method in
    order: skips it when finished, resumes it when interrupted, else starts it (a method
    ``incomplete`` is first moved to ``EXP/incomplete/``). After ``deadline`` (a
    ``time.monotonic()`` value) no method starts and the ones training stop at their next
    iteration boundary with a checkpoint. SIGINT/SIGTERM stop the same way; the entry's
    ``status`` is then ``signal`` and ``signal`` its number.

    Args:
        spec: the experiment (:func:`make_spec`).
        exp_dir: its directory (created if absent; a non-empty directory must hold its record).
        deadline: when to stop, or ``None``.
        argv: the command line stored in the record (default ``sys.argv``).
        start: the ``time.monotonic()`` value the command started at (its ``wall_s`` counts from
            there; default: now).
        workers: methods trained at once. 1: one after the other, in this process. More: each
            method in a spawned worker process (output in ``EXP/logs/<method>.log``), up to
            ``workers`` of them sharing the GPU, so one method's host work (its curriculum,
            evaluations, compilation) overlaps another's GPU work; the methods with an antagonist
            start first (:func:`launch_order`). A method's arithmetic is the
            same either way; only the ``perf/`` timings of its ``metrics.csv`` tell them apart.
            A method that fails in its worker (kept in the entry's ``failed``) does not stop the
            others: they train on, and the command then raises its error (status ``error``).
        echo: where the progress lines go.
    """
    if workers < 1:
        raise UserError(f"experiment: workers must be >= 1, got {workers}")
    exp_dir = Path(exp_dir)
    clock = time.monotonic() if start is None else start
    started = (_dt.datetime.now() - _dt.timedelta(seconds=time.monotonic() - clock)).isoformat(timespec="seconds")
    group = exp_dir.resolve().name
    configs = method_configs(spec, group)
    protocol = check_protocol(configs)
    record = _open_experiment(spec, exp_dir, protocol)
    entry: dict[str, Any] = {
        "argv": list(sys.argv if argv is None else argv), "started": started, "wall_s": 0.0,
        "device": device_name(), "git": _git(), "workers": workers,
        "status": "running", "trained": [], "resumed": [], "skipped": [], "finished": [], "remaining": [],
        "set_aside": {}, "method_wall_s": {}, "failed": {},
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
    running: dict[str, _MethodJob] = {}
    labels = {m: f"[{i}/{len(spec.methods)}] {m}" for i, m in enumerate(spec.methods, 1)}

    def on_signal(signum, frame) -> None:  # the trainer's own handlers take over while it trains in this process
        if "signal" in stop:  # a second signal: stop now
            raise KeyboardInterrupt
        stop["signal"] = signum
        for job in running.values():  # workers: finish the iteration, checkpoint, stop
            job.send_signal(signum)
        echo(f"gcl: got {signal.Signals(signum).name}; stopping " + (
            "the methods training at their next iteration boundary" if running else
            "before the next method's training"))

    def finish(job: _MethodJob) -> str:
        """Book a method's end: ``"finished"``, ``"stopped"`` (a checkpoint to resume from) or ``"failed"``."""
        del running[job.method]
        try:
            job.collect()
        except UserError as exc:  # a worker's error: the other methods train on
            entry["failed"][job.method] = str(exc)
            echo(f"{labels[job.method]}: failed; the other methods go on ({exc})")
            save()
            return "failed"
        entry["method_wall_s"][job.method] = round(entry["method_wall_s"].get(job.method, 0.0)
                                                   + job.end - job.start, 3)
        done = method_state(exp_dir, job.method, spec.seeds) == "finished"
        if done:
            entry["finished"].append(job.method)
        echo(f"{labels[job.method]}: {'finished' if done else 'stopped with a checkpoint'} "
             f"({job.end - job.start:.1f} s)")
        if job.stop_signal is not None:
            stop.setdefault("signal", int(job.stop_signal))
        save()
        return "finished" if done else "stopped"

    handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    echo(f"experiment {spec.name}: {exp_dir} ({len(spec.methods)} methods x {len(spec.seeds)} seeds "
         f"{list(spec.seeds)}, preset {spec.preset}, {protocol['student_env_steps']} student env-steps a run"
         + (f", {workers} at once" if workers > 1 else "") + ")")
    status = "done"
    try:
        for method in launch_order(configs, workers):
            state = method_state(exp_dir, method, spec.seeds)
            if state == "finished":
                entry["skipped"].append(method)
                echo(f"{labels[method]}: finished before, skipped")
                continue
            while len(running) >= workers and status == "done":  # wait for a free worker
                for job in _wait_any(list(running.values())):
                    if finish(job) == "stopped" and "signal" not in stop:
                        status = "time limit"  # stopped at the deadline
            if "signal" in stop or status != "done" or (
                    _deadline_passed(deadline) and (entry["trained"] or entry["resumed"])):
                status = "signal" if "signal" in stop else "time limit"
                break
            if state == "incomplete":
                aside = exp_dir / "incomplete" / f"{method}_{_dt.datetime.now():%Y%m%d_%H%M%S}"
                aside.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(str(exp_dir / method), str(aside))
                entry["set_aside"][method] = str(aside.relative_to(exp_dir))
                echo(f"{labels[method]}: started before without a checkpoint to resume from; moved to {aside}, "
                     f"starting again")
                state = "new"
            entry["trained" if state == "new" else "resumed"].append(method)
            save()
            echo(f"{labels[method]}: {'training' if state == 'new' else 'resuming'} seeds {list(spec.seeds)}"
                 + (f" (output: {log_path(exp_dir, method)})" if workers > 1 else ""))
            running[method] = _MethodJob(exp_dir, method, spec.method_overrides(method, group), spec.seeds,
                                         deadline, in_worker=workers > 1, cancelled=lambda: "signal" in stop)
        while running:
            for job in _wait_any(list(running.values())):
                if finish(job) == "stopped" and "signal" not in stop:
                    status = "time limit"
        if "signal" in stop:
            status = "signal"
        if entry["failed"]:
            raise UserError("; ".join(entry["failed"].values())
                            + ("" if len(entry["failed"]) == len(entry["trained"]) + len(entry["resumed"]) else
                               " (the other methods trained on)"))
    except BaseException:
        for job in running.values():
            job.send_signal(signal.SIGTERM)
        for job in running.values():
            if job.process is not None:
                job.process.join(timeout=300)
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
