"""``gcl train`` end to end: bad input exits 2 with one line, a sweep runs its jobs, SIGTERM checkpoints,
the smoke preset learns. (Every config leaf's bad values: ``tests/test_config.py``.)"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
import torch
from omegaconf import OmegaConf

from gcl.cli import main as gcl_main

TINY = [
    "preset=smoke", "env.num_envs=2", "env.sim.time_limit_s=3", "trainer.frames_per_env=12",
    "trainer.eval_interval=0", "trainer.checkpoint_interval=0", "trainer.progress_bar=false",
    "trainer.torch_threads=1", "ppo.minibatch_size=12", "ppo.epochs=1", "model.conv_channels=[4]",
    "model.hidden=[32]",
]


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("gcl: error: ")
    return err[0]


def test_bad_override_exits_2_with_one_line(capsys):
    assert gcl_main(["train", "trainer.no_such_key=1"]) == 2
    assert "trainer.no_such_key" in one_error_line(capsys)
    assert gcl_main(["train", "method=no_such_method"]) == 2
    assert "method/no_such_method" in one_error_line(capsys)


def test_resume_of_a_bad_run_dir_exits_2(capsys, tmp_path):
    assert gcl_main(["train", f"resume={tmp_path / 'absent'}"]) == 2
    assert "no such run directory" in one_error_line(capsys)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.yaml").write_text("seed: 0\n")
    assert gcl_main(["train", f"resume={tmp_path / 'run'}"]) == 2
    assert "no checkpoint" in one_error_line(capsys)
    assert gcl_main(["train", f"resume={tmp_path / 'run'}", "seed=3"]) == 2
    assert "drop the other overrides (seed=3)" in one_error_line(capsys)


def test_a_sweep_runs_one_run_per_job(capsys, tmp_path, taskset_path):
    assert gcl_main(["train", "-m", "seed=0,1", *TINY, "trainer.iterations=1", "trainer.final_test=false",
                     "trainer.snapshot_tasks=1", f"env.taskset={taskset_path}", f"runs_root={tmp_path}"]) == 0
    assert "Launching 2 jobs locally" in capsys.readouterr().out
    runs = sorted(p for p in tmp_path.iterdir() if p.name != "multirun")
    assert [OmegaConf.load(run / "config.yaml").seed for run in runs] == [0, 1]
    assert all((run / "checkpoints" / "last.pt").is_file() for run in runs)
    (sweep,) = (tmp_path / "multirun").iterdir()  # Hydra's record of the sweep
    assert (sweep / "multirun.yaml").is_file()


def test_a_batched_run_prints_each_seeds_results(capsys, tmp_path, taskset_path):
    assert gcl_main(["train", *TINY, "seeds=[0,1]", "trainer.iterations=1",
                     f"env.taskset={taskset_path}", f"run_dir={tmp_path / 'batch'}"]) == 0
    out = capsys.readouterr().out
    for seed in (0, 1):
        run = tmp_path / "batch" / f"s{seed}"
        assert f"run directory: {run}" in out and f"test eval:  {run / 'eval' / 'test.md'}" in out
    assert out.count("BARN score") == 2


def test_existing_run_dir_exits_2(capsys, tmp_path, taskset_path):
    (tmp_path / "taken").mkdir()
    assert gcl_main(["train", *TINY, f"env.taskset={taskset_path}", f"run_dir={tmp_path / 'taken'}"]) == 2
    assert "run directory already exists" in one_error_line(capsys)


def test_sigterm_saves_a_checkpoint_and_exits_cleanly(tmp_path, taskset_path):
    run_dir = tmp_path / "run"
    cmd = [sys.executable, "-c", "import sys; from gcl.cli import main; sys.exit(main())", "train", *TINY, "trainer.iterations=100000",
           f"env.taskset={taskset_path}", f"run_dir={run_dir}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    metrics = run_dir / "metrics.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if metrics.is_file() and len(metrics.read_text().splitlines()) >= 3:  # header + 2 iterations
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err
    assert "got SIGTERM" in err and f"gcl train resume={run_dir}" in out
    state = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=False)
    rows = metrics.read_text().splitlines()[1:]
    assert state["iteration"] == len(rows) >= 2
    assert not (run_dir / "eval").exists()  # an interrupted run is not evaluated


@pytest.mark.slow
def test_smoke_preset_learns_and_beats_a_random_policy(tmp_path, capsys):
    """``preset=smoke`` (default task set, final test evaluation on its 90 test maps) at a third of its
    iterations already beats a random policy; the full run's wall time and figures are in docs/training.md.
    One torch thread: the suite's two workers share the two cores (the preset's 2 threads each oversubscribe them)."""
    assert gcl_main(["train", "preset=smoke", "trainer.iterations=20", "trainer.torch_threads=1",
                     f"run_dir={tmp_path / 'run'}", "trainer.progress_bar=false"]) == 0
    capsys.readouterr()
    trained = json.loads((tmp_path / "run" / "eval" / "test.json").read_text())["summary"]
    assert gcl_main(["eval", str(tmp_path / "run"), "--policy", "random", "--json"]) == 0
    random_ = json.loads(capsys.readouterr().out)["summary"]
    assert trained["episodes"] == random_["episodes"] == 90
    assert trained["progress"] > random_["progress"], (trained, random_)


def test_eval_cli_on_a_trained_run(capsys, tmp_path, taskset_path):
    run_dir = tmp_path / "run"
    assert gcl_main(["train", *TINY, "trainer.iterations=1", "trainer.final_test=false",
                     f"env.taskset={taskset_path}", f"run_dir={run_dir}"]) == 0
    capsys.readouterr()
    assert gcl_main(["eval", str(run_dir), "--split", "val", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["split"] == "val" and result["policy"] == "student" and result["summary"]["episodes"] == 2
    assert json.loads((run_dir / "eval" / "val.json").read_text()) == result
    assert gcl_main(["eval", str(run_dir / "checkpoints" / "last.pt"), "--split", "val"]) == 0
    assert "| Navigation Progress (%) |" in capsys.readouterr().out
    assert gcl_main(["eval", str(run_dir), "--split", "val", "--actions", "sampled", "--json"]) == 0
    sampled = json.loads(capsys.readouterr().out)
    assert sampled["policy"] == "student (sampled actions)" and sampled["summary"]["episodes"] == 2
    assert json.loads((run_dir / "eval" / "val_sampled.json").read_text()) == sampled
    assert gcl_main(["eval", str(tmp_path / "nothing")]) == 2
    assert "no such run directory or checkpoint" in one_error_line(capsys)
    assert gcl_main(["eval", str(run_dir), "--split", "bogus"]) == 2
    assert "invalid choice" in one_error_line(capsys)
