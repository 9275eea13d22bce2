"""A trained student on the user's own maps, end to end on the real BARN worlds:
``gcl maps import barn [--split]``, ``gcl train env.taskset=FILE``, ``gcl eval RUN --tasks FILE``
and ``gcl render rollout RUN --tasks FILE``."""

from __future__ import annotations

import json
from pathlib import Path

import imageio.v3 as iio
import pytest

from barn_nav.maps import TaskSet
from gcl.cli import main as gcl_main
from test_cli_train import TINY, one_error_line

WORLDS = Path(__file__).resolve().parents[2] / "shared" / "barn" / "worlds"


@pytest.fixture(scope="module")
def worlds() -> list[str]:
    files = sorted(str(p) for p in WORLDS.glob("world_*.world"))
    if not files:
        pytest.skip(f"BARN reference worlds not found at {WORLDS} (a checkout without ../shared/barn)")
    return files


@pytest.fixture(scope="module")
def imported(worlds, tmp_path_factory) -> Path:
    """The worlds imported as they come: no split."""
    out = tmp_path_factory.mktemp("own") / "worlds.npz"
    assert gcl_main(["maps", "import", "barn", *worlds, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def split_file(worlds, tmp_path_factory) -> Path:
    """The worlds imported with three quarters in train."""
    out = tmp_path_factory.mktemp("own") / "worlds_split.npz"
    assert gcl_main(["maps", "import", "barn", *worlds, "--out", str(out), "--split", "0.75", "--seed", "3"]) == 0
    return out


@pytest.fixture(scope="module")
def run_dir(split_file, tmp_path_factory) -> Path:
    """A one-iteration run trained on the imported split file, validating and testing on it."""
    run = tmp_path_factory.mktemp("runs") / "run"
    assert gcl_main(["train", *TINY, "trainer.iterations=1", "trainer.eval_interval=1", "trainer.eval_max_maps=4",
                     f"env.taskset={split_file}", f"run_dir={run}"]) == 0
    return run


def test_import_split_is_seeded_and_trainable(worlds, split_file, run_dir, tmp_path, capsys):
    ts = TaskSet.load(split_file)
    assert len(ts) == len(worlds) and int((ts.split == 0).sum()) == round(0.75 * len(worlds))
    assert set(ts.split.tolist()) <= {0, 1} and ts.attrs["split_seed"] == 3
    again = tmp_path / "again.npz"
    assert gcl_main(["maps", "import", "barn", *worlds, "--out", str(again), "--split", "0.75", "--seed", "3"]) == 0
    assert again.read_bytes() == split_file.read_bytes()
    for name, code in (("train", 0), ("test", 1)):
        out = tmp_path / f"{name}.npz"
        assert gcl_main(["maps", "import", "barn", *worlds, "--out", str(out), "--split", name]) == 0
        assert (TaskSet.load(out).split == code).all()
    capsys.readouterr()
    # the run trained on the file: periodic validation and the final test evaluation ran on its maps
    test = json.loads((run_dir / "eval" / "test.json").read_text())
    assert test["summary"]["episodes"] == int((ts.split == 1).sum())
    assert set(test["episodes"]["map"]) == set(ts.subset("test").names)
    header = (run_dir / "metrics.csv").read_text().splitlines()[0].split(",")
    assert "val/success_rate" in header


def test_import_bad_split_exits_2(worlds, tmp_path, capsys):
    out = tmp_path / "x.npz"
    for bad in ("1.5", "-0.1", "half"):
        assert gcl_main(["maps", "import", "barn", *worlds, "--out", str(out), "--split", bad]) == 2
        assert "--split" in one_error_line(capsys)
    assert not out.exists()


def test_eval_on_an_imported_set_without_split_is_whole(run_dir, imported, capsys):
    ts = TaskSet.load(imported)
    assert (ts.split == -1).all()
    assert gcl_main(["eval", str(run_dir), "--tasks", str(imported), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["tasks"] == str(imported) and result["split"] == "all" and result["policy"] == "student"
    assert result["episodes"]["map"] == list(ts.names)
    assert json.loads((run_dir / "eval" / imported.stem / "all.json").read_text()) == result
    assert gcl_main(["eval", str(run_dir), "--tasks", str(imported)]) == 0
    table = capsys.readouterr().out
    assert table.startswith(f"Evaluation on `{imported}` split `all` ({len(ts)} episodes")
    assert "nan" not in table
    if result["summary"]["avg_steps"] is None:  # no success: JSON null, '-' in the table
        assert "| Avg. Steps | - |" in table


def test_eval_on_a_split_file_and_the_run_s_own_set(run_dir, split_file, capsys):
    ts = TaskSet.load(split_file)
    assert gcl_main(["eval", str(run_dir), "--tasks", str(split_file), "--json"]) == 0  # its test split
    result = json.loads(capsys.readouterr().out)
    assert result["split"] == "test" and result["episodes"]["map"] == list(ts.subset("test").names)
    assert gcl_main(["eval", str(run_dir), "--tasks", str(split_file), "--split", "train", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"]["map"] == list(ts.subset("train").names)
    # without --tasks: the run's own test split, as always, saved beside the training's own result
    assert gcl_main(["eval", str(run_dir), "--json"]) == 0
    own = json.loads(capsys.readouterr().out)
    assert own["split"] == "test" and own["tasks"] == str(split_file)
    assert own["episodes"]["map"] == result["episodes"]["map"]
    assert json.loads((run_dir / "eval" / "test.json").read_text()) == own


def test_eval_tasks_bad_input_exits_2(run_dir, imported, tmp_path, capsys):
    assert gcl_main(["eval", str(run_dir), "--tasks", str(tmp_path / "absent.npz")]) == 2
    assert "absent.npz: no such task file" in one_error_line(capsys)
    text = tmp_path / "notes.txt"
    text.write_text("not a task set\n")
    assert gcl_main(["eval", str(run_dir), "--tasks", str(text)]) == 2
    err = one_error_line(capsys)
    assert "notes.txt: not a task file" in err and "pickle" not in err
    assert gcl_main(["eval", str(run_dir), "--tasks", str(imported), "--split", "test"]) == 2
    assert "has no test split" in one_error_line(capsys)
    assert gcl_main(["eval", str(run_dir), "--tasks", str(imported), "--split", "val"]) == 2
    assert "--split val" in one_error_line(capsys)
    (tmp_path / "empty_run").mkdir()
    (tmp_path / "empty_run" / "config.yaml").write_text((run_dir / "config.yaml").read_text())
    assert gcl_main(["eval", str(tmp_path / "empty_run"), "--tasks", str(imported)]) == 2
    assert "no checkpoint" in one_error_line(capsys)
    assert not (tmp_path / "empty_run" / "eval").exists()


def test_render_the_student_on_an_imported_task(run_dir, imported, tmp_path, capsys):
    out = tmp_path / "student.gif"
    assert gcl_main(["render", "rollout", str(run_dir), "--tasks", str(imported), "--index", "2",
                     "--out", str(out)]) == 0
    text = capsys.readouterr().out
    frames = iio.imread(out, index=None)
    steps = int(round(3 / 0.15))  # TINY's 3 s time limit at 0.15 s per control step
    assert f"wrote {out} ({frames.shape[0]} frames, " in text and 2 <= frames.shape[0] <= steps + 1
    checkpoint = run_dir / "checkpoints" / "last.pt"
    assert gcl_main(["render", "rollout", str(checkpoint), "--tasks", str(imported), "--index", "9",
                     "--out", str(tmp_path / "x.gif")]) == 2
    assert "out of range" in one_error_line(capsys)
    assert gcl_main(["render", "rollout", str(run_dir), "--policy", "forward", "--out", str(tmp_path / "x.gif")]) == 2
    one_error_line(capsys)
    assert gcl_main(["render", "rollout", str(imported), "--tasks", str(imported),
                     "--out", str(tmp_path / "x.gif")]) == 2
    assert "--tasks goes with a run" in one_error_line(capsys)
    assert gcl_main(["render", "rollout", str(tmp_path / "no_run"), "--out", str(tmp_path / "x.gif")]) == 2
    assert "no such task file, run directory or checkpoint" in one_error_line(capsys)
    assert not (tmp_path / "x.gif").exists()


def test_eval_help_is_plain_text():
    from gcl.cli.eval import build_parser

    text = build_parser().format_help()
    assert "--tasks FILE" in text and "``" not in text and "`" not in text
