"""``gcl experiment`` on the real CPU simulator with tiny sizes: every method and seed into one directory, the
record of its commands, skip / resume / restart on re-runs, bad input; W&B groups, job types, tags and
summaries in real offline wandb files."""

from __future__ import annotations

import json
import math
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from gcl.cli import main as gcl_main
from gcl.experiment import (METHODS, aggregate, experiment_runs, launch_order, make_spec, method_configs,
                            method_state, run_experiment)

from test_cli_train import one_error_line

TINY = [
    "env.num_envs=2", "env.sim.time_limit_s=3", "trainer.iterations=2", "trainer.frames_per_env=12",
    "trainer.eval_interval=0", "trainer.checkpoint_interval=0", "trainer.progress_bar=false",
    "trainer.torch_threads=1", "trainer.snapshot_tasks=1", "ppo.minibatch_size=12", "ppo.epochs=1",
    "model.conv_channels=[4]", "model.hidden=[32]",
]


def tiny(taskset_path, *extra):
    """:data:`TINY` on the task file, then ``extra`` (which replaces TINY's override of the same key)."""
    keys = {e.split("=", 1)[0] for e in extra}
    return [*(o for o in TINY if o.split("=", 1)[0] not in keys), f"env.taskset={taskset_path}", *extra]


def record(exp):
    return json.loads((exp / "experiment.json").read_text())


def test_paper_experiment_end_to_end_interrupted_resumed_and_skipped(paper_experiment, tmp_path, capsys):
    """``gcl experiment paper --preset smoke --seeds 2`` (:func:`conftest.paper_experiment`): the first command
    stops at its (past) deadline inside the first method; the second resumes it and trains the rest; a third
    skips all; another seed count is refused."""
    first_out, second_out = paper_experiment.outputs
    assert "[1/7] gcl: stopped with a checkpoint" in first_out and "remaining: gcl, base_rl" in first_out
    assert "continue with: gcl experiment paper" in first_out
    stopped = paper_experiment.interrupted
    assert (stopped / "gcl" / "s0" / "checkpoints" / "last.pt").is_file()
    assert not list(stopped.rglob("test.json")) and not (stopped / "base_rl").exists()
    assert method_state(stopped, "gcl", [0, 1]) == "interrupted"
    (first,) = record(stopped)["commands"]
    assert first["status"] == "time limit" and first["trained"] == ["gcl"] and first["finished"] == []
    assert first["remaining"] == list(METHODS)

    exp, argv = paper_experiment.root, paper_experiment.argv
    assert "[1/7] gcl: resuming seeds [0, 1]" in second_out and "all 7 methods finished (2 commands" in second_out
    rec = record(exp)
    assert {k: rec[k] for k in ("name", "methods", "seeds", "preset")} == {
        "name": "paper", "methods": list(METHODS), "seeds": [0, 1], "preset": "smoke"}
    assert rec["overrides"] == paper_experiment.overrides
    assert set(rec["git"]) == {"commit", "dirty"}  # git_info of the checkout (None outside one)
    assert rec["protocol"] == {"iterations": 2, "student_envs": 2, "frames_per_env": 12, "student_env_steps": 48}
    second = rec["commands"][1]
    assert second["status"] == "done" and second["resumed"] == ["gcl"] and second["trained"] == list(METHODS[1:])
    assert second["finished"] == list(METHODS) and second["remaining"] == [] and second["skipped"] == []
    assert second["argv"] == ["gcl", *argv] and second["device"] == "cpu" and second["wall_s"] > 0
    assert set(second["method_wall_s"]) == set(METHODS)
    for method in METHODS:
        for seed in (0, 1):
            run = exp / method / f"s{seed}"
            test = json.loads((run / "eval" / "test.json").read_text())
            assert test["split"] == "test" and test["summary"]["episodes"] == 8
            cfg = OmegaConf.load(run / "config.yaml")
            assert (cfg.method.name, cfg.seed, cfg.trainer.iterations) == (method, seed, 2)
            assert cfg.logger.group == "exp" and cfg.trainer.time_budget_s is None
            assert [int(r.split(",")[0]) for r in (run / "metrics.csv").read_text().splitlines()[1:]] == [1, 2]
            assert (run / "media" / "tasks_100.png").is_file() and (run / "media" / "tasks_100.npz").is_file()
    assert [r.root.name for r in experiment_runs(exp)["clutr"]] == ["s0", "s1"]

    exp = tmp_path / "exp"  # the commands below change the record: on a copy
    shutil.copytree(paper_experiment.root, exp, ignore=shutil.ignore_patterns("checkpoints"))
    argv = [*argv[:7], str(exp), *argv[8:]]
    assert gcl_main(argv) == 0
    assert "[7/7] gcl_wo_perf: finished before, skipped" in capsys.readouterr().out
    third = record(exp)["commands"][2]
    assert third["skipped"] == list(METHODS) and third["trained"] == third["resumed"] == []

    before = (exp / "experiment.json").read_text()
    assert gcl_main([*argv[:5], "3", *argv[6:]]) == 2
    assert "holds another experiment (seeds: [0, 1] there, [0, 1, 2] in this command)" in one_error_line(capsys)
    assert gcl_main([*argv, "ppo.epochs=2"]) == 2
    assert "overrides: " in one_error_line(capsys)
    assert (exp / "experiment.json").read_text() == before and not (exp / "gcl" / "s2").exists()
    changed = json.loads(before)
    changed["protocol"]["iterations"] = 3  # as if the methods had been started under other presets
    (exp / "experiment.json").write_text(json.dumps(changed))
    assert gcl_main(argv) == 2
    assert "its methods were started with {'iterations': 3" in one_error_line(capsys)


def test_a_method_stopped_before_its_first_checkpoint_is_set_aside_and_restarted(taskset_path, tmp_path):
    spec = make_spec("paper", [0], ["base_rl"], "smoke", tiny(taskset_path))
    exp = tmp_path / "exp"
    run_experiment(spec, exp, deadline=time.monotonic() - 1, argv=["test"], echo=lambda line: None)
    run = exp / "base_rl" / "s0"
    (run / "checkpoints" / "last.pt").unlink()  # as if the command had been killed before it
    rows = (run / "metrics.csv").read_text()
    assert method_state(exp, "base_rl", [0]) == "incomplete"
    entry = run_experiment(spec, exp, argv=["test"], echo=lambda line: None)
    (aside,) = (exp / "incomplete").iterdir()
    assert aside.name.startswith("base_rl_") and entry["set_aside"] == {"base_rl": f"incomplete/{aside.name}"}
    assert (aside / "s0" / "metrics.csv").read_text() == rows  # nothing lost
    assert entry["trained"] == entry["finished"] == ["base_rl"] and method_state(exp, "base_rl", [0]) == "finished"


@pytest.mark.parametrize("workers", [1, 2])
def test_sigterm_stops_the_experiment_at_an_iteration_boundary_with_a_checkpoint(taskset_path, tmp_path, workers):
    """SIGTERM to the experiment's process; with workers it passes the signal on to them (``python -m gcl``: a
    spawned worker imports the package's ``__main__`` without running the CLI again)."""
    exp = tmp_path / "exp"
    launcher = (["-c", "import sys; from gcl.cli import main; sys.exit(main())"] if workers == 1 else ["-m", "gcl"])
    cmd = [sys.executable, *launcher, "experiment", "paper", "--preset", "smoke", "--seed-list", "3",
           "--methods", "base_rl,manual_cl", "--out", str(exp), "--workers", str(workers),
           *tiny(taskset_path, "trainer.iterations=100000")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    metrics = exp / "base_rl" / "s3" / "metrics.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if metrics.is_file() and len(metrics.read_text().splitlines()) >= 2:
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err and "continue with: gcl experiment paper" in out
    (entry,) = record(exp)["commands"]
    assert entry["status"] == "signal" and entry["signal"] == signal.SIGTERM
    assert (exp / "base_rl" / "s3" / "checkpoints" / "last.pt").is_file()
    assert method_state(exp, "base_rl", [3]) == "interrupted"
    if workers == 1:
        assert entry["trained"] == ["base_rl"] and not (exp / "manual_cl").exists()
    else:
        assert entry["trained"] == ["base_rl", "manual_cl"] and entry["finished"] == []
        assert "Traceback" not in (exp / "logs" / "base_rl.log").read_text()
        assert "got SIGTERM; finishing iteration" in (exp / "logs" / "base_rl.log").read_text()


def _learning_columns(metrics_csv):
    """A metrics.csv without its timing columns (``perf/``): what a run computed."""
    header, *rows = [line.split(",") for line in metrics_csv.read_text().splitlines()]
    keep = [i for i, name in enumerate(header) if not name.startswith("perf/")]
    return [[row[i] for i in keep] for row in [header, *rows]]


def test_methods_trained_in_worker_processes_compute_what_they_compute_alone(paper_experiment, tmp_path, capsys):
    """``--workers 2``: two methods at once, each in its own process; a first command stops at its deadline, the
    second resumes one and starts the other beside it. Every seed's metrics (timings aside) and test result
    are those of the same method trained in the experiment's own process (:func:`conftest.paper_experiment`)."""
    exp = tmp_path / "exp"  # the same W&B group name as the reference's
    argv = ["experiment", "paper", "--preset", "smoke", "--seeds", "2", "--methods", "base_rl,manual_cl",
            "--out", str(exp), "--workers", "2", *paper_experiment.overrides]
    assert gcl_main([*argv, "--time-limit-s", "0"]) == 0
    assert "[1/2] base_rl: stopped with a checkpoint" in capsys.readouterr().out
    assert not (exp / "manual_cl").exists()
    assert gcl_main(argv) == 0
    out = capsys.readouterr().out
    assert "2 at once" in out and "all 2 methods finished (2 commands" in out
    first, second = record(exp)["commands"]
    assert first["workers"] == second["workers"] == 2 and first["status"] == "time limit"
    assert second["resumed"] == ["base_rl"] and second["trained"] == ["manual_cl"]
    assert sorted(second["finished"]) == ["base_rl", "manual_cl"] and second["remaining"] == []
    for method in ("base_rl", "manual_cl"):
        assert "Traceback" not in (exp / "logs" / f"{method}.log").read_text()
        for seed in (0, 1):
            ours, alone = exp / method / f"s{seed}", paper_experiment.root / method / f"s{seed}"
            assert _learning_columns(ours / "metrics.csv") == _learning_columns(alone / "metrics.csv")
            assert (json.loads((ours / "eval" / "test.json").read_text())["summary"]
                    == json.loads((alone / "eval" / "test.json").read_text())["summary"])
    assert gcl_main(["report", str(exp), "--out", str(tmp_path / "docs")]) == 0
    text = (tmp_path / "docs" / "results.md").read_text()
    assert "methods that trained side by side, `--workers` > 1, shared the device" in text
    hardware = text.split("## Hardware, commit, commands, wall time", 1)[1]
    assert "| Workers |" in hardware and hardware.count("| 2 | cpu |") == 2
    assert "| 2 | cpu | time limit | - |" in hardware and "| 2 | cpu | done | " in hardware  # how each ended


def test_with_workers_the_methods_with_an_antagonist_start_first(taskset_path):
    spec = make_spec("paper", [0], None, "smoke", tiny(taskset_path))
    configs = method_configs(spec, "exp")
    assert launch_order(configs, 1) == list(METHODS)
    assert launch_order(configs, 2) == ["gcl", "clutr", "gcl_wo_real", "gcl_wo_task", "gcl_wo_perf",
                                            "base_rl", "manual_cl"]


def test_a_method_that_fails_in_its_worker_leaves_the_others_training_and_ends_with_its_error(
        taskset_path, tmp_path, capsys):
    exp = tmp_path / "exp"
    argv = ["experiment", "paper", "--preset", "smoke", "--seed-list", "0", "--methods", "base_rl,manual_cl",
            "--out", str(exp), *tiny(taskset_path)]
    assert gcl_main([*argv, "--time-limit-s", "0"]) == 0  # in this process: base_rl's first iteration, a checkpoint
    assert not (exp / "manual_cl").exists()
    argv += ["--workers", "2"]
    checkpoint = exp / "base_rl" / "s0" / "checkpoints" / "last.pt"
    checkpoint.write_bytes(b"not a checkpoint")
    assert gcl_main(argv) == 2
    captured = capsys.readouterr()
    errors = captured.err.strip().splitlines()
    assert len(errors) == 1 and errors[0].startswith("gcl: error: ")
    message = errors[0]
    assert "method base_rl failed in its worker (exit status 1)" in message and "logs/base_rl.log" in message
    assert str(checkpoint) in message and message.endswith("(the other methods trained on)")
    assert "[1/2] base_rl: failed; the other methods go on" in captured.out
    assert "[2/2] manual_cl: finished" in captured.out
    log = (exp / "logs" / "base_rl.log").read_text()
    assert "Traceback (most recent call last)" in log and "lost sys.stderr" not in log  # the worker's own error
    assert str(checkpoint) in log.strip().splitlines()[-1]
    assert checkpoint.read_bytes() == b"not a checkpoint"  # nothing overwritten
    second = record(exp)["commands"][1]
    assert second["status"] == "error" and list(second["failed"]) == ["base_rl"]
    assert second["finished"] == ["manual_cl"] and second["remaining"] == ["base_rl"]
    assert (exp / "manual_cl" / "s0" / "eval" / "test.json").is_file()


@pytest.mark.parametrize("args, message", [
    (["seed=3"], "seed= is set by the experiment itself"),
    (["trainer.time_budget_s=60"], "trainer.time_budget_s= is set by the experiment itself"),
    (["trainer.no_such_key=1"], "trainer.no_such_key"),
    (["ppo.lr=-1"], "invalid ppo.lr="),
    (["--methods", "gcl,nope"], "--methods must name distinct methods of gcl, base_rl"),
    (["--seeds", "0"], "--seeds must be >= 1"),
    (["--seeds", "2", "--seed-list", "0,1"], "not allowed with argument"),
    (["--seed-list", "1,1"], "the seeds must be distinct integers >= 0"),
    (["--preset", "huge"], "preset/huge"),
    (["--time-limit-s", "-1"], "--time-limit-s must be >= 0"),
    (["--workers", "0"], "--workers must be >= 1"),
])
def test_bad_input_exits_2_and_writes_nothing(taskset_path, tmp_path, capsys, args, message):
    exp = tmp_path / "exp"
    assert gcl_main(["experiment", "paper", "--preset", "smoke", "--out", str(exp), *args,
                     *tiny(taskset_path)]) == 2
    assert message in one_error_line(capsys)
    assert not exp.exists()


def test_a_directory_that_is_not_an_experiment_is_refused_untouched(taskset_path, tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine\n")
    assert gcl_main(["experiment", "paper", "--preset", "smoke", "--out", str(tmp_path), *tiny(taskset_path)]) == 2
    assert "not empty and not an experiment directory" in one_error_line(capsys)
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_aggregate_is_the_mean_and_sample_std_of_the_defined_values():
    stats = aggregate([{"a": 1.0, "b": math.nan}, {"a": 2.0, "b": 4.0}, {"a": 6.0, "b": math.nan}])
    assert stats["a"] == {"mean": 3.0, "std": pytest.approx(math.sqrt(7.0)), "n": 3}
    assert stats["b"]["mean"] == 4.0 and math.isnan(stats["b"]["std"]) and stats["b"]["n"] == 1


# ------------------------------------------------------------------ W&B, offline
def wandb_records(path):
    """The records of an offline W&B run file (``run-<id>.wandb``: W&B's header, then the LevelDB log
    format of 32 KiB blocks, each record a protobuf ``Record`` of wandb's own schema)."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:4] == b":W&B"
    pos, block, pending = 7, 32768, b""
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a header is padding
            pos += block - pos % block
            continue
        _, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        chunk, pos = data[pos + 7:pos + 7 + length], pos + 7 + length
        if kind in (1, 4):  # a full record, or the last piece of one
            yield wandb_internal_pb2.Record.FromString(pending + chunk)
            pending = b""
        elif kind in (2, 3):  # its first or a middle piece
            pending += chunk


def wandb_run(run_dir):
    """``(run record, summary {key: value}, history rows)`` of the one offline W&B run under ``run_dir/wandb``."""
    (path,) = (run_dir / "wandb").glob("**/offline-run-*/run-*.wandb")
    run, summary, history = None, {}, []
    for rec in wandb_records(path):
        kind = rec.WhichOneof("record_type")
        if kind == "run":
            run = run or rec.run
        elif kind == "summary":
            summary.update({u.key or ".".join(u.nested_key): json.loads(u.value_json) for u in rec.summary.update})
        elif kind == "history":
            history.append({item.key or ".".join(item.nested_key): json.loads(item.value_json)
                            for item in rec.history.item})
    return run, summary, history


@pytest.fixture
def offline_wandb(monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")  # restored afterwards (TorchRL's logger sets it for the process)
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_CONSOLE", "off")  # wandb's console capture would patch the process's streams


def test_several_run_loggers_are_separate_wandb_runs_alive_together(tmp_path, offline_wandb):
    from gcl.logging import LoggerConfig, RunLogger

    cfg = LoggerConfig(backend="wandb", group="exp7", tags=("paper",))
    loggers = [RunLogger(tmp_path / f"s{seed}", cfg, f"s{seed}", job_type="gcl", tags=("gcl", f"seed={seed}"))
               for seed in (0, 1)]
    assert loggers[0].wandb_id != loggers[1].wandb_id
    for seed, logger in enumerate(loggers):  # both alive: interleaved rows
        logger.log(1, 24, {"train/return": 1.0 + seed})
    for seed, logger in enumerate(loggers):
        logger.log(2, 48, {"train/return": 3.0 + seed})
        logger.log_summary({"test/success_rate": 50.0 + seed, "test/avg_steps": math.nan, "test/episodes": 8})
        logger.close()
    for seed in (0, 1):
        run, summary, history = wandb_run(tmp_path / f"s{seed}")
        assert (run.run_group, run.job_type, list(run.tags)) == ("exp7", "gcl", ["paper", "gcl", f"seed={seed}"])
        assert summary["test/success_rate"] == 50.0 + seed and summary["test/avg_steps"] is None
        assert summary["test/episodes"] == 8
        assert [row["train/return"] for row in history] == [1.0 + seed, 3.0 + seed]
        assert (tmp_path / f"s{seed}" / "metrics.csv").read_text().splitlines()[0] == "iteration,frames,train/return"


def test_experiment_runs_share_a_wandb_group_with_method_job_type_seed_tags_and_test_summary(
        taskset_path, tmp_path, offline_wandb):
    spec = make_spec("paper", [0, 1], ["manual_cl"], "smoke", tiny(taskset_path, "logger=wandb",
                                                                     "trainer.iterations=1"))
    run_experiment(spec, tmp_path / "exp_w", argv=["test"], echo=lambda line: None)
    for seed in (0, 1):
        run_dir = tmp_path / "exp_w" / "manual_cl" / f"s{seed}"
        run, summary, _ = wandb_run(run_dir)
        assert (run.run_group, run.job_type, list(run.tags)) == ("exp_w", "manual_cl", ["manual_cl", f"seed={seed}"])
        test = json.loads((run_dir / "eval" / "test.json").read_text())["summary"]
        assert {k[len("test/"):]: v for k, v in summary.items() if k.startswith("test/")} == test


def test_git_info_outside_a_checkout_takes_the_commit_the_copy_was_made_from(tmp_path, monkeypatch):
    from gcl.runs import git_info

    monkeypatch.delenv("GCL_GIT_COMMIT", raising=False)
    assert git_info(tmp_path) == {"commit": None, "dirty": None}
    monkeypatch.setenv("GCL_GIT_COMMIT", "0123abcd")
    assert git_info(tmp_path) == {"commit": "0123abcd", "dirty": None}
    assert git_info(None) == {"commit": "0123abcd", "dirty": None}  # an installed gcl, or a copy without .git
    repo = Path(__file__).resolve().parents[1]  # a checkout: the named commit still wins (a remote copy's
    assert git_info(repo) == {"commit": "0123abcd", "dirty": None}  # .git may be of another commit)


def test_a_failed_workers_error_is_its_traceback_exception_line_not_the_hints_after_it():
    from gcl.experiment import error_line

    log = ["Traceback (most recent call last):", '  File "ppo.py", line 333, in _step',
           "torch.AcceleratorError: CUDA error: operation failed due to a previous error during capture",
           "For debugging consider passing CUDA_LAUNCH_BLOCKING=1",
           "Compile with `TORCH_USE_CUDA_DSA` to enable device-side assertions.", ""]
    assert error_line(log) == "torch.AcceleratorError: CUDA error: operation failed due to a previous error during capture"
    assert error_line(["gcl: error: something else"]) == "gcl: error: something else"  # no traceback: the last line
    assert error_line([]) is None
