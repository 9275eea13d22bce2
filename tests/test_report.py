"""gcl report on a real tiny experiment directory: the session's ``gcl experiment paper --preset smoke --seeds 2``
(:func:`conftest.paper_experiment`, 7 methods x 2 seeds trained on the CPU)."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import shlex
import shutil

import numpy as np
import pytest

from gcl.cli import main as gcl_main
from gcl.errors import UserError
from gcl.report import (ABLATIONS, METHODS, PAPER_ABLATION_SUCCESS, PAPER_CLAIMS, PAPER_TABLE_I, PAPER_TABLE_II,
                        PROTOCOL_CHOICES, REPORT_TITLE, TABLE_II_METRICS, BootstrapConfig, Claim,
                        bootstrap_difference_interval, bootstrap_mean_interval, ceiling_note, check_claim,
                        check_trend_claim, compute_report, curriculum_trend, draw_environments, load_experiment,
                        load_seed_run, method_label, paper_offsets, relative_gain, seed_band, seed_stat,
                        write_report)
from test_cli_train import one_error_line

SEEDS = (0, 1)


@pytest.fixture(scope="module")
def experiment(paper_experiment):
    """The directory of :func:`conftest.paper_experiment`: 7 methods x seeds 0, 1 (read only)."""
    return paper_experiment.root


@pytest.fixture(scope="module")
def loaded(experiment):
    """:func:`experiment` read by :func:`gcl.report.load_experiment`."""
    return load_experiment(experiment)


@pytest.fixture(scope="module")
def report(experiment, tmp_path_factory):
    """``(markdown path, its text, the numbers JSON, stdout)`` of ``gcl report EXPERIMENT --out <tmp>/docs``."""
    docs = tmp_path_factory.mktemp("report") / "docs"
    with contextlib.redirect_stdout(io.StringIO()) as out:
        assert gcl_main(["report", str(experiment), "--out", str(docs)]) == 0
    md = docs / "results.md"
    return md, md.read_text(), json.loads((docs / "results.json").read_text()), out.getvalue()


def table(text: str, heading: str) -> list[list[str]]:
    """The body rows (cells) of the first markdown table under ``## heading``."""
    section = text.split(f"## {heading}", 1)[1].split("\n## ", 1)[0]
    lines = [ln for ln in section.splitlines() if ln.startswith("|")]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[2:]]


def test_report_of_the_paper_experiment_writes_every_table_and_figure(experiment, report):
    """``gcl experiment paper --preset smoke --seeds 2`` on the CPU (the fixture), then ``gcl report --out docs``:
    every figure file linked from docs/results.md, every section, Table II's rows of every method (ours from the
    runs' test.json, and the paper's), Table III's of every ablation."""
    md, text, data, out = report
    assert out.strip() == f"report: {md} (14 runs of 7 methods)"
    assert sorted(p.name for p in md.parent.iterdir()) == ["results", "results.json", "results.md"]
    assert sorted(p.name for p in (md.parent / "results").iterdir()) == [
        "curriculum.png", "difficulty.png", "environments.png", "learning_curves.png"]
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
    assert "**Missing:**" not in text and "no data for this figure" not in text
    plateau, at = data["plateau"], data["learning_speed"]["methods"]["base_rl"]["at"]
    assert plateau["at"] == {str(p): at[str(p)] for p in (50, 75, 100)}
    assert plateau["rise"] == pytest.approx(at["100"] - at["75"]) and plateau["levelled"] == (plateau["rise"] <= 5.0)
    assert "Budget against Base RL's plateau: its mean validation success at 50, 75 and 100% of the budget" in text
    assert ("**levelled off**" if plateau["levelled"] else "**still rising**") in text
    record = json.loads((experiment / "experiment.json").read_text())
    methods = record["methods"]
    assert sorted(methods) == sorted(METHODS) and data["methods"] == methods
    assert data["provenance"]["commits"] == ([record["git"]["commit"]] if record["git"]["commit"] else [])
    assert table(text, "Hardware, commit, commands, wall time") == [
        [str(i), f"`{shlex.join(c['argv'])}`", c["started"], f"{c['wall_s']:.1f}", "1", "cpu", c["status"],
         ", ".join(method_label(m) for m in c["finished"]) or "-"]
        for i, c in enumerate(record["commands"], 1)]
    # a method's seeds trained as one batch, each logging the batch's wall time: the method counts it once
    def wall_s(method, seed):
        with open(experiment / method / f"s{seed}" / "metrics.csv", newline="") as f:
            return [float(row["perf/wall_time_s"]) for row in csv.DictReader(f) if row["perf/wall_time_s"]][-1]

    walls = {m: [wall_s(m, s) for s in SEEDS] for m in methods}
    assert all(data["budget"][m]["method_wall_s"] == pytest.approx(max(w)) for m, w in walls.items())
    total = sum(max(w) for w in walls.values()) / 60
    assert f"the seeds of a method that trained as one batch count once): {total:.1f} min" in text

    def test_values(method, metric):
        return [json.loads((experiment / method / f"s{s}" / "eval" / "test.json").read_text())["summary"][metric]
                for s in SEEDS]

    rows = table(text, "Table II")
    assert all(len(r) == 2 + len(TABLE_II_METRICS) for r in rows)
    by_method = {}
    current = None
    for r in rows:
        current = r[0].strip("*") or current
        by_method.setdefault(current, {})[r[1]] = r[2:]
    assert list(by_method) == [METHODS[m] for m in methods]
    for m in methods:  # ours: mean over the seeds' test.json, sample std, interval around the mean
        success = test_values(m, "success_rate")
        stat = data["table_ii"][m]["success_rate"]
        assert stat["n"] == 2 and stat["mean"] == pytest.approx(np.mean(success))
        assert stat["std"] == pytest.approx(np.std(success, ddof=1))
        assert stat["lo"] <= stat["mean"] <= stat["hi"]
        assert by_method[METHODS[m]]["here"][0].startswith(f"{np.mean(success):.2f} ± ")
        assert by_method[METHODS[m]]["here"][1].startswith(f"{np.mean(test_values(m, 'progress')):.2f}")
    for m in PAPER_TABLE_II:
        mean, std = PAPER_TABLE_II[m]["success_rate"]
        assert by_method[METHODS[m]]["paper"][0] == f"{mean:.2f} ± {std:.2f}"
    for m in ABLATIONS:  # the paper's Table II has no ablations: their paper row is Table III's success
        assert by_method[METHODS[m]]["paper"] == [f"{PAPER_ABLATION_SUCCESS[m]:.2f}"] + ["-"] * 5

    rows = table(text, "Table III")
    assert [r[0] for r in rows] == [METHODS[m] for m in (*ABLATIONS, "gcl")]
    gcl = np.mean(test_values("gcl", "success_rate"))
    for r, m in zip(rows, ABLATIONS):
        success = np.mean(test_values(m, "success_rate"))
        assert r[1].startswith(f"{success:.2f} ± ")
        gain = relative_gain(gcl, success)
        assert r[2] == (f"{gain:+.2f}" if math.isfinite(gain) else "-")
    assert rows[3][1].startswith(f"{gcl:.2f} ± ") and rows[3][2] == "–"
    # the paper's gains follow from its successes by the relative formula
    assert [r[4] for r in rows] == ["+7.19", "+2.49", "+5.35", "–"]
    assert [r[3] for r in rows] == [f"{PAPER_ABLATION_SUCCESS[m]:.2f}" for m in ABLATIONS] + ["81.85"]


def test_protocol_sets_the_runs_hyperparameters_beside_the_papers_and_says_how_the_others_were_chosen(report):
    """The protocol section: the paper's Table I against the values the runs used (read from their configs, the
    smoke fixture's overrides included), and each value the paper does not give with how it was chosen."""
    md, text, data, _ = report
    protocol = text.split("## Protocol (measured)", 1)[1].split("\n## ", 1)[0]
    rows = {r["key"]: r for r in data["table_i"]}
    assert list(rows) == [key for _, key, _ in PAPER_TABLE_I]
    assert rows["ppo.lr"]["here"] == [3e-4] and rows["ppo.lr"]["same"]
    assert rows["method.teacher.ppo.lr"]["here"] == [1e-4] and rows["method.teacher.ppo.epochs"]["same"]
    assert rows["env.num_envs"]["here"] == [2] and not rows["env.num_envs"]["same"]  # the fixture's 2 envs
    assert "| Student learning rate | `ppo.lr` | 0.0003 | 0.0003 | yes |" in protocol
    assert "| Parallel environments | `env.num_envs` | 128 | 2 | no |" in protocol
    choices = {c["key"]: c for c in data["choices"]}
    assert list(choices) == [key for key, _ in PROTOCOL_CHOICES]
    assert choices["ppo.minibatch_size"]["here"] == [12] and sorted(choices["method.epsilon"]["here"]) == [0.0, 0.5]
    assert f"| `ppo.minibatch_size` | 12 | {dict(PROTOCOL_CHOICES)['ppo.minibatch_size']} |" in protocol
    assert "the test split is read only by each run's final evaluation" in protocol


def test_what_holds_states_each_ordering_from_the_numbers(loaded, report):
    _, text, data, _ = report
    section = text.split("## What holds here", 1)[1].split("\n## ", 1)[0]
    bullets = [ln for ln in section.splitlines() if ln.startswith("- **")]
    assert len(bullets) == len(PAPER_CLAIMS) + 1 == len(data["claims"]) + 1  # the orderings, then the trend
    assert bullets[-1].startswith(f"- **{data['trend_claim']['verdict']}**: GCL's tasks gain obstacle density")
    for claim, res, bullet in zip(PAPER_CLAIMS, data["claims"], bullets):
        ours = [np.mean([r.test_metric(claim.metric) for r in loaded.finished(m)]) for m in (claim.better, claim.worse)]
        lead = ours[0] - ours[1]
        assert res["advantage"] == pytest.approx(lead)
        assert (res["verdict"] == "does not hold") == (lead <= 0)
        if res["verdict"] == "holds":
            assert res["interval"][0] > 0
        assert bullet.startswith(f"- **{res['verdict']}**: {METHODS[claim.better]} > {METHODS[claim.worse]}")


def test_the_curriculum_trend_compares_the_first_and_last_quarter_of_the_tasks_given(loaded, report):
    _, text, data, _ = report
    trend = curriculum_trend(loaded)
    assert set(trend) == set(METHODS)  # every method logs the tasks it gave
    for m, runs in loaded.runs.items():
        for key in ("curriculum/task_density", "curriculum/task_path_length"):
            y = [r.series(key)[1] for r in runs]
            k = [max(1, round(0.25 * len(v))) for v in y]
            first = [v[:n].mean() for v, n in zip(y, k)]
            last = [v[-n:].mean() for v, n in zip(y, k)]
            assert trend[m][key]["first"].mean == pytest.approx(np.mean(first))
            assert trend[m][key]["last"].mean == pytest.approx(np.mean(last))
            assert trend[m][key]["change"].mean == pytest.approx(np.mean(last) - np.mean(first))
    assert data["curriculum_trend"]["gcl"]["curriculum/task_density"]["change"]["mean"] == pytest.approx(
        trend["gcl"]["curriculum/task_density"]["change"].mean)
    rows = {r[0]: r for r in table(text, "Curriculum progression (paper Fig. 4)")}
    assert set(rows) == set(METHODS.values())
    assert rows["GCL"][1] == f"{trend['gcl']['curriculum/task_density']['first'].mean:.3f} ± " \
        f"{trend['gcl']['curriculum/task_density']['first'].std:.3f}"

    def claim(*changes):
        stat = seed_stat(changes)
        return check_trend_claim({"gcl": {"curriculum/task_density": {"first": stat, "last": stat, "change": stat}}})

    assert claim(0.01, 0.02, 0.015)["verdict"] == "holds"  # every seed rose: the interval lies above 0
    assert claim(0.05, -0.01, 0.001)["verdict"] == "holds in the mean only"
    assert claim(0.01)["verdict"] == "holds in the mean only"  # one seed: no interval
    assert claim(-0.01, 0.005)["verdict"] == "does not hold"
    assert check_trend_claim({})["verdict"] == "not measured"


def test_the_absolute_values_are_set_against_the_papers(loaded, report):
    _, text, data, _ = report
    t2 = compute_report(loaded)["table_ii"]
    offsets = paper_offsets(t2)
    measured = {k for k in TABLE_II_METRICS for m in PAPER_TABLE_II if m in t2 and t2[m][k].n}
    assert set(offsets) == measured - {"barn_score"}  # the paper gives no BARN score
    for k, o in offsets.items():
        ours = {m: t2[m][k].mean for m in PAPER_TABLE_II if m in t2 and t2[m][k].n}
        assert o["methods"] == len(ours)
        assert o["higher"] == sum(v > PAPER_TABLE_II[m][k][0] for m, v in ours.items())
        assert o["lower"] == sum(v < PAPER_TABLE_II[m][k][0] for m, v in ours.items())
    assert data["paper_offsets"] == offsets
    o = offsets["success_rate"]
    assert (f"Task Success (%) is higher here for {o['higher']} and lower for {o['lower']} of {o['methods']} methods"
            in text)


def test_a_lead_is_measured_in_the_metrics_good_direction(loaded):
    ahead = check_claim(loaded, Claim("gcl", "base_rl", "progress", "test"))
    behind = check_claim(loaded, Claim("base_rl", "gcl", "progress", "test"))
    assert ahead.advantage == pytest.approx(ahead.ours[0] - ahead.ours[1]) == pytest.approx(-behind.advantage)
    assert "does not hold" in (ahead.verdict, behind.verdict)
    a, b = ([r.test_metric("avg_steps") for r in loaded.finished(m)] for m in ("gcl", "base_rl"))
    steps = check_claim(loaded, Claim("gcl", "base_rl", "avg_steps", "test"))  # fewer steps is better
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


def test_curves_run_on_student_env_steps(experiment, loaded):
    steps = json.loads((experiment / "experiment.json").read_text())["protocol"]["student_env_steps"]
    for m, runs in loaded.runs.items():
        for run in runs:
            np.testing.assert_array_equal(run.student_steps, run.metrics["perf/student_env_steps"])
            assert run.student_steps[-1] == steps
        x, mean, std, n = seed_band(runs, "val/success_rate")
        assert n == 2 and len(x) == len(mean) == len(std) == 2  # evaluated at both iterations
        np.testing.assert_array_equal(x, runs[0].metrics["perf/student_env_steps"])
    data = compute_report(loaded)
    assert {b["student"].mean for b in data["budget"].values()} == {steps}  # every method the same budget
    for m, b in data["budget"].items():  # the antagonist's steps are the frames beyond the student's
        assert b["antagonist"].mean == np.mean([r.final("perf/antagonist_env_steps") for r in loaded.runs[m]])
    assert data["budget"]["gcl"]["antagonist"].mean == steps and data["budget"]["base_rl"]["antagonist"].mean == 0


def test_environment_figure_draws_the_task_grids(loaded, tmp_path):
    """From media/tasks_<pct>.npz (the trainer's task snapshots): one row per share of training."""
    from barn_nav.maps.paths import shortest_paths

    run = loaded.runs["gcl"][0]
    env = draw_environments(run, tmp_path / "env.png", "test")
    assert list(env["rows"]) == [25, 50, 75, 100] and env["path"] == tmp_path / "env.png"
    with np.load(run.run.media / "tasks_100.npz") as f:
        shown = f["grids"][:4]
    assert env["rows"][100]["tasks"] == len(shown) == 2  # trainer.snapshot_tasks
    assert env["rows"][100]["path_length"] == pytest.approx(float(np.nanmean(shortest_paths(shown)[0])))
    assert (tmp_path / "env.png").stat().st_size > 5000


def test_gcl_runs_without_task_snapshots_leave_the_environment_figure_out(experiment, tmp_path):
    shutil.copytree(experiment / "gcl", tmp_path / "gcl", ignore=shutil.ignore_patterns("checkpoints", "*.npz"))
    assert draw_environments(load_experiment(tmp_path).runs["gcl"][0], tmp_path / "env.png", "test") is None
    md = write_report(tmp_path, tmp_path / "out")
    data = json.loads(md.with_suffix(".json").read_text())
    assert data["figures"]["environments"] is None and data["environments"] is None
    assert not (tmp_path / "out" / "results" / "environments.png").exists()
    section = md.read_text().split("## Environments GCL generated (paper Fig. 5)", 1)[1].split("\n## ", 1)[0]
    assert section.strip() == "(no data for this figure: no GCL run has task snapshots, media/tasks_<pct>.npz)"


def test_unfinished_and_missing_runs_are_reported(paper_experiment, tmp_path):
    """The experiment's own runs: Manual CL removed (not run), GCL's seed 1 as the first command left it
    (interrupted), a third seed in the record that no method started."""
    exp_dir = tmp_path / "exp"
    shutil.copytree(paper_experiment.root, exp_dir, ignore=shutil.ignore_patterns("checkpoints"))
    shutil.rmtree(exp_dir / "manual_cl")
    shutil.rmtree(exp_dir / "gcl" / "s1")
    shutil.copytree(paper_experiment.interrupted / "gcl" / "s1", exp_dir / "gcl" / "s1")
    (exp_dir / "experiment.json").write_text(json.dumps({
        "methods": ["base_rl", "manual_cl", "gcl"], "seeds": [0, 1, 2], "preset": "smoke", "overrides": ["env.num_envs=2"],
        "commands": [{"argv": ["gcl", "experiment", "paper", "--seeds", "3"], "started": "2026-01-02T03:04:05",
                      "wall_s": 12.5, "device": "cpu"}]}))
    exp = load_experiment(exp_dir)
    assert exp.methods == ["base_rl", "manual_cl", "gcl", "clutr", "gcl_wo_perf", "gcl_wo_real", "gcl_wo_task"]
    assert exp.missing_methods == ["manual_cl"]  # the record's methods, then the others found
    assert ("base_rl", 2, "not started") in exp.missing_runs
    assert ("gcl", 1, "unfinished (iteration 1 of 2, no eval/test.json)") in exp.missing_runs
    md = write_report(exp, tmp_path / "out", name="results")
    text, data = md.read_text(), json.loads(md.with_suffix(".json").read_text())
    assert "GCL seed 1: unfinished (iteration 1 of 2, no eval/test.json)" in text
    assert "Manual CL: not run" in text and "Base RL seed 2: not started" in text
    rows = {r[0]: r for r in table(text, "Table II") if r[0]}
    assert rows["**GCL**"][2].endswith("(1 of 3 seeds)") and rows["**Manual CL**"][2] == "not run"
    assert rows["**Base RL**"][2].endswith("(2 of 3 seeds)")
    assert data["table_ii"]["gcl"]["success_rate"]["n"] == 1
    not_measured = [r for r in data["claims"] if r["verdict"] == "not measured"]
    assert {(r["better"], r["worse"]) for r in not_measured} == {("gcl", "manual_cl")} and len(not_measured) == 3
    assert text.count("- **not measured**: GCL > Manual CL") == 3
    commands = table(text, "Hardware, commit, commands, wall time")
    assert commands == [["1", "`gcl experiment paper --seeds 3`", "2026-01-02T03:04:05", "12.5", "1", "cpu", "-", "-"]]
    assert "side by side" not in text  # one method at a time: no note on overlapping wall times
    assert "Preset `smoke`, overrides: `env.num_envs=2`." in text


def test_ceiling_note_points_to_the_dense_maps_and_the_learning_speed(loaded):
    data = compute_report(loaded)
    base = data["table_ii"]["base_rl"]["success_rate"].mean
    assert ceiling_note(loaded, data, threshold=base + 1.0) is None
    note = ceiling_note(loaded, data, threshold=base)
    dense = max(data["by_difficulty"]["base_rl"], key=float)
    assert note.startswith(f"**Base RL is near the ceiling here:** {base:.2f}% test success")
    assert f"on the densest maps (p = {dense}" in note


def test_bad_experiment_directories_give_one_error_line(experiment, tmp_path, capsys):
    assert gcl_main(["report", str(tmp_path / "nothing")]) == 2
    assert "no such experiment directory" in one_error_line(capsys)
    (tmp_path / "empty").mkdir()
    assert gcl_main(["report", str(tmp_path / "empty")]) == 2
    assert "not an experiment directory (no run directories <method>/s<seed>/" in one_error_line(capsys)

    bad = tmp_path / "bad"
    shutil.copytree(experiment / "base_rl" / "s0", bad / "base_rl" / "s0", ignore=shutil.ignore_patterns("checkpoints"))
    (bad / "base_rl" / "s0" / "media" / "tasks_100.npz").write_bytes(b"not a zip")
    with pytest.raises(UserError, match="tasks_100.npz: not a task snapshot"):
        draw_environments(load_seed_run("base_rl", 0, bad / "base_rl" / "s0"), tmp_path / "env.png", "test")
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


def test_the_report_takes_a_name_and_a_title(experiment, report, tmp_path):
    assert report[1].splitlines()[0] == f"# {REPORT_TITLE}"  # the default heading
    title = "GCL on BARN at CPU smoke scale"
    assert gcl_main(["report", str(experiment), "--out", str(tmp_path), "--name", "cpu", "--title", title]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cpu", "cpu.json", "cpu.md"]
    text = (tmp_path / "cpu.md").read_text()
    assert text.splitlines()[0] == f"# {title}" and "](cpu/learning_curves.png)" in text


def test_the_plateau_check_says_whether_base_rl_was_still_rising():
    from gcl.report import plateau_check

    def data(a50, a75, a100):
        return {"learning_speed": {"methods": {"base_rl": {"at": {25: 10.0, 50: a50, 75: a75, 100: a100}}}}}

    assert plateau_check(data(70.0, 80.0, 84.0)) == {"method": "base_rl", "at": {50: 70.0, 75: 80.0, 100: 84.0},
                                                     "rise": 4.0, "threshold": 5.0, "levelled": True}
    assert plateau_check(data(40.0, 60.0, 75.0))["levelled"] is False
    assert plateau_check(data(40.0, float("nan"), 75.0)) is None  # no validation point in the last quarter
    assert plateau_check({"learning_speed": {"methods": {}}}) is None  # no Base RL run


def test_the_report_says_which_commands_failed_and_which_runs_were_trained_again():
    from gcl.report import _md_command_incidents

    commands = [{"status": "error", "failed": {"gcl_wo_real": "worker exit status 1"}, "set_aside": {}},
                {"status": "done", "failed": {}, "set_aside": {"gcl_wo_real": "incomplete/gcl_wo_real_1"}}]
    lines = _md_command_incidents(commands)
    assert lines[0] == "What went wrong on the way:"
    assert lines[2] == "- Command 1: GCL w/o real failed: worker exit status 1"
    assert lines[3].startswith("- Command 2: GCL w/o real's unfinished run") and "`incomplete/gcl_wo_real_1`" in lines[3]
    assert _md_command_incidents([{"status": "done"}]) == []
