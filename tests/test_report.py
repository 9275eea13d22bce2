"""gcl report on a real tiny experiment directory: real CPU trainings of three methods, two seeds each."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from gcl.cli import main as gcl_main
from gcl.config import compose
from gcl.errors import UserError
from gcl.report import (ABLATIONS, METHODS, PAPER_ABLATION_SUCCESS, PAPER_CLAIMS, PAPER_TABLE_II, TABLE_II_METRICS,
                        BootstrapConfig, Claim, bootstrap_difference_interval, bootstrap_mean_interval, ceiling_note,
                        check_claim, compute_report, draw_environments, load_experiment, relative_gain, seed_band,
                        write_report)
from gcl.trainer import Trainer
from test_cli_train import one_error_line
from test_trainer import TINY

RUN_METHODS = ("base_rl", "gcl", "gcl_wo_real")
SEEDS = (0, 1)


def train(taskset_path, method, run_dir, seed, until=None):
    cfg = compose([*TINY, f"env.taskset={taskset_path}", f"method={method}", f"run_dir={run_dir}", f"seed={seed}",
                   "trainer.iterations=2", "trainer.eval_interval=1", "trainer.checkpoint_interval=1"])
    trainer = Trainer(cfg)
    try:
        trainer.train(until)
    finally:
        trainer.close()


@pytest.fixture(scope="module")
def experiment(taskset_path, tmp_path_factory):
    """An experiment directory of real tiny runs: base_rl, gcl, gcl_wo_real x seeds 0, 1 (no experiment.json)."""
    root = tmp_path_factory.mktemp("exp")
    for method in RUN_METHODS:
        for seed in SEEDS:
            train(taskset_path, method, root / method / f"s{seed}", seed)
    return root


@pytest.fixture(scope="module")
def report(experiment, tmp_path_factory):
    """``(markdown path, its text, the numbers JSON)`` of the report of :func:`experiment`."""
    md = write_report(experiment, tmp_path_factory.mktemp("report"))
    return md, md.read_text(), json.loads(md.with_suffix(".json").read_text())


def table(text: str, heading: str) -> list[list[str]]:
    """The body rows (cells) of the first markdown table under ``## heading``."""
    section = text.split(f"## {heading}", 1)[1].split("\n## ", 1)[0]
    lines = [ln for ln in section.splitlines() if ln.startswith("|")]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[2:]]


def test_report_writes_every_table_and_figure(report):
    md, text, data = report
    for figure in ("curriculum", "learning_curves", "environments", "difficulty"):
        link = f"results/{figure}.png"
        assert f"]({link})" in text and data["figures"][figure] == link
        png = md.parent / link  # the link resolves from the markdown's folder
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    for heading in ("Protocol (measured)", "Table II: test performance", "Table III: ablations", "What holds here",
                    "Curriculum progression (paper Fig. 4)", "Learning curves", "Speed of learning",
                    "Environments GCL generated (paper Fig. 5)", "Per-difficulty breakdown",
                    "Hardware, commit, commands, wall time"):
        assert f"\n## {heading}\n" in text, heading


def test_table_ii_has_ours_and_the_papers_rows_per_method(experiment, report):
    _, text, data = report
    rows = table(text, "Table II")
    assert all(len(r) == 2 + len(TABLE_II_METRICS) for r in rows)
    by_method = {}
    current = None
    for r in rows:
        current = r[0].strip("*") or current
        by_method.setdefault(current, {})[r[1]] = r[2:]
    assert list(by_method) == list(METHODS.values())
    for m in RUN_METHODS:  # ours: mean over the seeds' test.json, sample std, interval around the mean
        success = [json.loads((experiment / m / f"s{s}" / "eval" / "test.json").read_text())["summary"]["success_rate"]
                   for s in SEEDS]
        stat = data["table_ii"][m]["success_rate"]
        assert stat["n"] == 2 and stat["mean"] == pytest.approx(np.mean(success))
        assert stat["std"] == pytest.approx(np.std(success, ddof=1))
        assert stat["lo"] <= stat["mean"] <= stat["hi"]
        assert by_method[METHODS[m]]["here"][0].startswith(f"{np.mean(success):.2f} ± ")
    for m in PAPER_TABLE_II:
        mean, std = PAPER_TABLE_II[m]["success_rate"]
        assert by_method[METHODS[m]]["paper"][0] == f"{mean:.2f} ± {std:.2f}"
    for m in set(METHODS) - set(RUN_METHODS):  # missing methods are reported, not dropped
        assert by_method[METHODS[m]]["here"][0] == "not run"
    assert "**Missing:** Manual CL: not run; CLUTR: not run; GCL w/o task: not run" in text


def test_table_iii_gives_gcls_gain_over_each_ablation(report):
    _, text, data = report
    rows = table(text, "Table III")
    assert [r[0] for r in rows] == [METHODS[m] for m in (*ABLATIONS, "gcl")]
    # the paper's gains follow from its successes by the relative formula
    assert [r[4] for r in rows] == ["+7.19", "+2.49", "+5.35", "–"]
    assert [r[3] for r in rows] == [f"{PAPER_ABLATION_SUCCESS[m]:.2f}" for m in ABLATIONS] + ["81.85"]
    real = next(r for r in data["table_iii"] if r["method"] == "gcl_wo_real")
    gcl = data["table_ii"]["gcl"]["success_rate"]["mean"]
    expected = relative_gain(gcl, real["success"]["mean"])
    assert (real["gain"] is None and not math.isfinite(expected)) or real["gain"] == pytest.approx(expected)
    assert rows[1][1] == "not run" and rows[2][1] == "not run"


def test_what_holds_states_each_ordering_from_the_numbers(experiment, report):
    _, text, data = report
    section = text.split("## What holds here", 1)[1].split("\n## ", 1)[0]
    bullets = [ln for ln in section.splitlines() if ln.startswith("- **")]
    assert len(bullets) == len(PAPER_CLAIMS) == len(data["claims"])
    exp = load_experiment(experiment)
    for claim, res in zip(PAPER_CLAIMS, data["claims"]):
        ours = [np.mean([r.test_metric(claim.metric) for r in exp.finished(m)]) if exp.finished(m) else None
                for m in (claim.better, claim.worse)]
        if None in ours:
            assert res["verdict"] == "not measured"
            continue
        lead = ours[0] - ours[1]
        assert res["advantage"] == pytest.approx(lead)
        assert (res["verdict"] == "does not hold") == (lead <= 0)
        if res["verdict"] == "holds":
            assert res["interval"][0] > 0
    assert sum(b.startswith("- **not measured**") for b in bullets) == sum(
        r["verdict"] == "not measured" for r in data["claims"]) > 0


def test_a_lead_is_measured_in_the_metrics_good_direction(experiment):
    exp = load_experiment(experiment)
    ahead = check_claim(exp, Claim("gcl", "base_rl", "progress", "test"))
    behind = check_claim(exp, Claim("base_rl", "gcl", "progress", "test"))
    assert ahead.advantage == pytest.approx(ahead.ours[0] - ahead.ours[1]) == pytest.approx(-behind.advantage)
    assert "does not hold" in (ahead.verdict, behind.verdict)
    a, b = ([r.test_metric("avg_steps") for r in exp.finished(m)] for m in ("gcl", "base_rl"))
    steps = check_claim(exp, Claim("gcl", "base_rl", "avg_steps", "test"))  # fewer steps is better
    if np.isfinite(a).any() and np.isfinite(b).any():
        assert steps.advantage == pytest.approx(np.nanmean(b) - np.nanmean(a))
    else:  # no successful test episode: Avg. Steps is undefined
        assert steps.verdict == "not measured"


def test_bootstrap_is_seeded_and_brackets_the_mean():
    values = [71.0, 80.0, 76.5, 90.0, 68.0]
    lo, hi = bootstrap_mean_interval(values)
    assert (lo, hi) == bootstrap_mean_interval(values)  # deterministic
    assert min(values) < lo < np.mean(values) < hi < max(values)
    assert bootstrap_mean_interval(values, BootstrapConfig(seed=1)) != (lo, hi)
    assert bootstrap_mean_interval([5.0, 5.0]) == (5.0, 5.0)
    assert all(math.isnan(v) for v in bootstrap_mean_interval([math.nan]))
    d_lo, d_hi = bootstrap_difference_interval(values, [v - 10.0 for v in values])
    assert d_lo < 10.0 < d_hi
    assert relative_gain(81.85, 76.36) == pytest.approx(7.19, abs=5e-3)
    assert math.isnan(relative_gain(50.0, 0.0))


def test_curves_run_on_student_env_steps(experiment):
    exp = load_experiment(experiment)
    for m in RUN_METHODS:
        run = exp.runs[m][0]
        agents = 2 if m != "base_rl" else 1  # GCL's antagonist plays as many steps beside the student
        expected = run.metrics.get("perf/student_env_steps", run.metrics["frames"] / agents)
        np.testing.assert_allclose(run.student_steps, expected)
        x, mean, std, n = seed_band(exp.runs[m], "val/success_rate")
        assert n == 2 and len(x) == len(mean) == len(std) == 2  # evaluated at both iterations
        np.testing.assert_allclose(x, expected)
    data = compute_report(exp)
    assert len({b["student"].mean for b in data["budget"].values()}) == 1  # every method the same budget
    assert data["budget"]["gcl"]["antagonist"].mean == data["budget"]["gcl"]["student"].mean
    assert data["budget"]["base_rl"]["antagonist"].mean == 0


def test_environment_figure_draws_the_task_grids(experiment, taskset_path, tmp_path):
    """From media/tasks_XXX.npz (the trainer's task snapshots): one row per share of training."""
    from barn_nav.maps import TaskSet
    from barn_nav.maps.paths import shortest_paths

    run_dir = tmp_path / "gcl" / "s0"
    shutil.copytree(experiment / "gcl" / "s0", run_dir)
    grids = TaskSet.load(taskset_path).grids
    for i, pct in enumerate((25, 50, 75, 100)):
        if not (run_dir / "media" / f"tasks_{pct:03d}.npz").is_file():  # runs from before the trainer saved them
            np.savez(run_dir / "media" / f"tasks_{pct:03d}.npz", grids=grids[2 * i: 2 * i + 2])
    run = load_experiment(tmp_path).runs["gcl"][0]
    env = draw_environments(run, tmp_path / "env.png", "test")
    assert env["source"] == "grids" and list(env["rows"]) == [25, 50, 75, 100]
    with np.load(run_dir / "media" / "tasks_100.npz") as f:
        shown = f["grids"][:4]
    assert env["rows"][100]["path_length"] == pytest.approx(float(np.nanmean(shortest_paths(shown)[0])))
    assert (tmp_path / "env.png").stat().st_size > 5000


def test_unfinished_and_missing_runs_are_reported(experiment, taskset_path, tmp_path):
    exp_dir = tmp_path / "exp"
    shutil.copytree(experiment, exp_dir, ignore=shutil.ignore_patterns("checkpoints"))
    train(taskset_path, "gcl", exp_dir / "gcl" / "s2", 2, until=1)  # interrupted: no test result yet
    (exp_dir / "experiment.json").write_text(json.dumps({
        "methods": ["base_rl", "manual_cl", "gcl"], "seeds": [0, 1, 2], "preset": "smoke", "overrides": ["env.num_envs=2"],
        "commands": [{"argv": ["gcl", "experiment", "paper", "--seeds", "3"], "start": "2026-01-02T03:04:05",
                      "wall_s": 12.5, "device": "cpu"}]}))
    exp = load_experiment(exp_dir)
    assert exp.methods == ["base_rl", "manual_cl", "gcl", "gcl_wo_real"]  # the record's, then the others found
    assert exp.missing_methods == ["manual_cl"]
    assert ("base_rl", 2, "not started") in exp.missing_runs
    assert ("gcl", 2, "unfinished (iteration 1 of 2, no eval/test.json)") in exp.missing_runs
    text = write_report(exp, tmp_path / "out", name="results").read_text()
    assert "GCL seed 2: unfinished (iteration 1 of 2, no eval/test.json)" in text
    assert "Manual CL: not run" in text
    rows = {r[0]: r for r in table(text, "Table II") if r[0]}
    assert rows["**GCL**"][2].endswith("(2 of 3 seeds)")
    commands = table(text, "Hardware, commit, commands, wall time")
    assert commands == [["1", "`gcl experiment paper --seeds 3`", "2026-01-02T03:04:05", "12.5", "cpu"]]
    assert "Preset `smoke`, overrides: `env.num_envs=2`." in text


def test_ceiling_note_points_to_the_dense_maps_and_the_learning_speed(experiment):
    exp = load_experiment(experiment)
    data = compute_report(exp)
    base = data["table_ii"]["base_rl"]["success_rate"].mean
    assert ceiling_note(exp, data, threshold=base + 1.0) is None
    note = ceiling_note(exp, data, threshold=base)
    dense = max(data["by_difficulty"]["base_rl"], key=float)
    assert note.startswith(f"**Base RL is near the ceiling here:** {base:.2f}% test success")
    assert f"on the densest maps (p = {dense}" in note


def test_cli_writes_the_report(experiment, tmp_path, capsys):
    assert gcl_main(["report", str(experiment), "--out", str(tmp_path / "docs")]) == 0
    assert (tmp_path / "docs" / "results.md").is_file()
    assert sorted(p.name for p in (tmp_path / "docs" / "results").iterdir()) == [
        "curriculum.png", "difficulty.png", "environments.png", "learning_curves.png"]
    assert "results.md (6 runs of 3 methods; not run: manual_cl, clutr, gcl_wo_task, gcl_wo_perf)" in \
        capsys.readouterr().out


def test_bad_experiment_directories_give_one_error_line(experiment, tmp_path, capsys):
    assert gcl_main(["report", str(tmp_path / "nothing")]) == 2
    assert "no such experiment directory" in one_error_line(capsys)
    (tmp_path / "empty").mkdir()
    assert gcl_main(["report", str(tmp_path / "empty")]) == 2
    assert "not an experiment directory (no run directories <method>/s<seed>/" in one_error_line(capsys)

    bad = tmp_path / "bad"
    shutil.copytree(experiment / "base_rl" / "s0", bad / "base_rl" / "s0", ignore=shutil.ignore_patterns("checkpoints"))
    (bad / "experiment.json").write_text("{not json")
    assert gcl_main(["report", str(bad)]) == 2
    assert "experiment.json: not a readable JSON file" in one_error_line(capsys)
    (bad / "experiment.json").unlink()
    metrics = bad / "base_rl" / "s0" / "metrics.csv"
    metrics.write_text(metrics.read_text().replace("\n2,", "\nx,", 1))
    assert gcl_main(["report", str(bad)]) == 2
    assert "metrics.csv: row 3, column 'iteration': 'x' is not a number" in one_error_line(capsys)
    assert not (bad / "report").exists()  # nothing written on bad input
    with pytest.raises(UserError, match="--name must be a plain file name"):
        write_report(experiment, tmp_path / "out", name="a/b")
