"""``gcl eval`` over several real tiny runs: an experiment directory by method, a batched run's directory,
runs one by one; per-run rows and mean +- std; the single-run output unchanged."""

from __future__ import annotations

import json
import statistics

import pytest

from gcl.cli import main as gcl_main
from gcl.evaluate import METRIC_NAMES
from gcl.experiment import make_spec, run_experiment

TINY = [
    "env.num_envs=2", "env.sim.time_limit_s=3", "trainer.iterations=1", "trainer.frames_per_env=12",
    "trainer.eval_interval=0", "trainer.checkpoint_interval=0", "trainer.progress_bar=false",
    "trainer.torch_threads=1", "trainer.snapshot_tasks=1", "ppo.minibatch_size=12", "ppo.epochs=1",
    "model.conv_channels=[4]", "model.hidden=[32]",
]


@pytest.fixture(scope="module")
def exp(taskset_path, tmp_path_factory):
    """An experiment of two methods x two seeds, one iteration each, with its final tests."""
    exp = tmp_path_factory.mktemp("eval_runs") / "exp"
    spec = make_spec("paper", [0, 1], ["base_rl", "manual_cl"], "smoke", [*TINY, f"env.taskset={taskset_path}"])
    run_experiment(spec, exp, argv=["test"], echo=lambda line: None)
    return exp


def final_test(run):
    return json.loads((run / "eval" / "test.json").read_text())["summary"]


def test_an_experiment_directory_is_evaluated_run_by_run_and_by_method(exp, capsys):
    trained = {r: final_test(exp / r) for r in ("base_rl/s0", "base_rl/s1", "manual_cl/s0", "manual_cl/s1")}
    assert gcl_main(["eval", str(exp), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [(r["group"], r["run"]) for r in out["runs"]] == [(r.split("/")[0], str(exp / r)) for r in trained]
    for row in out["runs"]:  # the same deterministic evaluation as the trainer's final test, written again
        rel = row["run"][len(str(exp)) + 1:]
        assert row["summary"] == final_test(exp / rel)
        # the trainer evaluated both seeds stacked, gcl eval one run alone: the same up to float rounding
        assert row["summary"].keys() == trained[rel].keys()
        for key, value in trained[rel].items():
            assert row["summary"][key] == (value if value is None else pytest.approx(value, rel=1e-6, nan_ok=True)), key
    assert list(out["groups"]) == ["base_rl", "manual_cl"]
    for method, stats in out["groups"].items():
        runs = [trained[f"{method}/s{seed}"] for seed in (0, 1)]
        for key in ("success_rate", "progress", "avg_reward", "barn_score"):
            values = [r[key] for r in runs]
            assert stats[key]["n"] == 2
            assert stats[key]["mean"] == pytest.approx(statistics.mean(values))
            assert stats[key]["std"] == pytest.approx(statistics.stdev(values))

    assert gcl_main(["eval", str(exp)]) == 0
    table = capsys.readouterr().out
    assert table.startswith("Evaluation of 4 runs on ")
    assert "| " + " | ".join(METRIC_NAMES.values()) + " |" in table
    lines = table.splitlines()
    assert [line.split(" | ")[1] for line in lines if line.startswith("| base_rl |") or line.startswith(
        "| **base_rl** |")] == [str(exp / "base_rl" / "s0"), str(exp / "base_rl" / "s1"), "mean ± std of 2 runs"]
    progress = [trained[f"manual_cl/s{s}"]["progress"] for s in (0, 1)]
    (mean_row,) = [line for line in lines if line.startswith("| **manual_cl** |")]
    assert f"| {statistics.mean(progress):.2f} ± {statistics.stdev(progress):.2f} |" in mean_row


def test_runs_one_by_one_form_one_group_and_a_method_directory_is_its_runs(exp, capsys):
    runs = [str(exp / "manual_cl" / "s1"), str(exp / "base_rl" / "s0")]
    assert gcl_main(["eval", *runs, "--split", "val", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["split"] == "val" and [r["run"] for r in out["runs"]] == runs
    assert list(out["groups"]) == ["runs"] and out["groups"]["runs"]["progress"]["n"] == 2
    for run in runs:  # each run's result is written into it, as for one run
        assert json.loads((exp / run / "eval" / "val.json").read_text())["summary"]["episodes"] == 2
    assert gcl_main(["eval", str(exp / "base_rl"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out["groups"]) == ["base_rl"] and [r["run"] for r in out["runs"]] == [
        str(exp / "base_rl" / "s0"), str(exp / "base_rl" / "s1")]


def test_one_run_prints_what_it_always_printed(exp, capsys):
    run = exp / "base_rl" / "s1"
    assert gcl_main(["eval", str(run)]) == 0
    assert capsys.readouterr().out == (run / "eval" / "test.md").read_text()
    assert gcl_main(["eval", str(run), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads((run / "eval" / "test.json").read_text())


def test_a_directory_without_runs_or_a_run_without_checkpoint_exits_2_before_evaluating(exp, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert gcl_main(["eval", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"gcl: error: {tmp_path / 'empty'}: not a run directory (no config.yaml) and no run "
                   f"directories under it"]
    (tmp_path / "started").mkdir()
    (tmp_path / "started" / "config.yaml").write_text((exp / "base_rl" / "s0" / "config.yaml").read_text())
    assert gcl_main(["eval", str(exp / "base_rl" / "s0"), str(tmp_path / "started"), "--split", "train"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "started: run has no checkpoint" in err[0]
    assert not (exp / "base_rl" / "s0" / "eval" / "train.json").exists()
