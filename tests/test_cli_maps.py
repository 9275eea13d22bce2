"""``gcl maps``: build, show, stats and the one-line errors (exit status 2, nothing written)."""

import json
from pathlib import Path

import numpy as np
import pytest

from barn_nav.maps import TaskSet, default_taskset
from barn_nav.maps.generator import generate_taskset
from gcl.cli import main

BARN = Path(__file__).resolve().parents[2] / "shared" / "barn"


@pytest.fixture(scope="module")
def small_file(tmp_path_factory) -> Path:
    ts = generate_taskset(seed=2, n_per_pair=2, design="per_pair")
    ts.split[:] = 0
    return ts.save(tmp_path_factory.mktemp("tasks") / "small.npz")


def test_show_writes_png(tmp_path, small_file):
    out = tmp_path / "task.png"
    assert main(["maps", "show", str(small_file), "--index", "3", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_show_default(tmp_path):
    out = tmp_path / "d.png"
    assert main(["maps", "show", "default", "--index", "0", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000


def test_stats_json(capsys, small_file):
    assert main(["maps", "stats", str(small_file), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["overall"]["count"] == 24 and len(stats["groups"]) == 12
    group = stats["groups"]["p=0.20 s=3"]
    assert group["count"] == 2 and group["train"] == 2
    assert set(group["tortuosity"]) == {"count", "mean", "std", "min", "median", "max"}
    assert group["path_length"]["min"] >= 10.0


def test_stats_text_default(capsys):
    assert main(["maps", "stats", "default"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("overall: 300 tasks (210 train / 90 test)")
    ts = default_taskset()
    n = int((np.isclose(ts.fill_prob, 0.30) & (ts.smooth_iters == 4)).sum())
    assert f"p=0.30 s=4: {n} tasks" in out


def test_build_is_byte_stable(tmp_path, monkeypatch):
    import barn_nav.maps.dataset as dataset

    designs = []

    def small_build(seed=0, design="per_pair"):
        designs.append(design)
        ts = generate_taskset(seed=seed, n_per_pair=1, design=design, with_metrics=False)
        return dataset.assign_split(ts, seed)

    monkeypatch.setattr(dataset, "build_default_taskset", small_build)
    a, b, c = tmp_path / "a.npz", tmp_path / "b.npz", tmp_path / "c.npz"
    assert main(["maps", "build", "--out", str(a), "--seed", "4"]) == 0
    assert main(["maps", "build", "--out", str(b), "--seed", "4"]) == 0
    assert a.read_bytes() == b.read_bytes()
    assert main(["maps", "build", "--out", str(c), "--seed", "4", "--design", "equal-draws"]) == 0
    assert designs == ["per_pair", "per_pair", "equal_draws"]
    per_pair = TaskSet.load(a)
    assert len(TaskSet.load(c)) == len(per_pair) == 12 and len(set(per_pair.fill_prob.tolist())) == 4


def test_compare_with_real(capsys):
    if not (BARN / "barn300.npz").is_file():
        pytest.skip(f"real BARN data not found at {BARN} (../shared/barn next to the checkout)")
    assert main(["maps", "compare", str(BARN / "barn300.npz")]) == 0
    out = capsys.readouterr().out
    assert "| default | 300 | obstacle cells |" in out and "| 167.083 |" in out and out.count("\n") == 2 + 7 + 1 + 2 + 12


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("gcl: error: ")
    return err


def test_missing_file(tmp_path, capsys):
    out = tmp_path / "x.png"
    assert main(["maps", "show", str(tmp_path / "nope.npz"), "--index", "0", "--out", str(out)]) == 2
    assert "nope.npz" in _error_line(capsys) and not out.exists()


def test_garbled_file(tmp_path, capsys):
    bad = tmp_path / "garbled.npz"
    bad.write_bytes(b"PK\x03\x04 garbage")
    assert main(["maps", "stats", str(bad)]) == 2
    assert "garbled.npz" in _error_line(capsys)


def test_index_out_of_range(tmp_path, capsys, small_file):
    out = tmp_path / "x.png"
    assert main(["maps", "show", str(small_file), "--index", "24", "--out", str(out)]) == 2
    err = _error_line(capsys)
    assert "small.npz" in err and "out of range" in err
    assert not out.exists()
    assert main(["maps", "export", str(small_file), "--index", "-1", "--format", "obj", "--out", str(out)]) == 2
    assert not out.exists()


def test_bad_arguments(capsys):
    assert main(["maps", "show", "default"]) == 2
    _error_line(capsys)
    assert main(["maps", "frobnicate"]) == 2
    _error_line(capsys)


def test_compare_missing_file(tmp_path, capsys):
    assert main(["maps", "compare", str(tmp_path / "barn300.npz")]) == 2
    assert "barn300.npz" in _error_line(capsys)


def test_import_missing_file(tmp_path, capsys):
    out = tmp_path / "imported.npz"
    assert main(["maps", "import", "barn", str(tmp_path / "world_9.world"), "--out", str(out)]) == 2
    assert "world_9.world" in _error_line(capsys) and not out.exists()


def test_not_a_task_file_says_so_without_numpy_advice(tmp_path, capsys):
    text = tmp_path / "notes.npz"
    text.write_text("a text file\n")
    array = tmp_path / "grid.npy"
    np.save(array, np.zeros((30, 30), bool))
    objects = tmp_path / "objects.npz"
    np.savez(objects, grids=np.array([{"a": 1}], dtype=object))
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    for path, why in ((text, "not an .npz archive"), (array, "not an .npz archive"),
                      (objects, "it holds pickled Python objects"), (other, "missing arrays")):
        for cmd in (["maps", "stats", str(path)], ["maps", "show", str(path), "--index", "0",
                                                   "--out", str(tmp_path / "x.png")]):
            assert main(cmd) == 2
            err = _error_line(capsys)
            assert f"{path}: not a task file ({why}" in err and "allow_pickle" not in err, err
    assert not (tmp_path / "x.png").exists()


def test_build_without_out_writes_the_working_directory(tmp_path, monkeypatch, capsys):
    import barn_nav.maps.dataset as dataset

    def small_build(seed=0, design="per_pair"):
        return dataset.assign_split(generate_taskset(seed=seed, n_per_pair=1, with_metrics=False), seed)

    monkeypatch.setattr(dataset, "build_default_taskset", small_build)
    monkeypatch.chdir(tmp_path)
    assert main(["maps", "build"]) == 0
    assert f"to {Path('barn_default.npz')}" in capsys.readouterr().out
    assert len(TaskSet.load(tmp_path / "barn_default.npz")) == 12
    assert len(default_taskset()) == 300  # the shipped set is untouched


def test_import_split_fractions(tmp_path):
    ts = TaskSet.from_grids(np.stack([np.zeros((30, 30), bool)] * 5))
    a, b = ts.with_split(0.7, seed=1), ts.with_split(0.7, seed=1)
    assert int((a.split == 0).sum()) == 4 and int((a.split == 1).sum()) == 1  # 3.5 rounds up
    assert np.array_equal(a.split, b.split) and (ts.split == -1).all()  # a copy; the original keeps no split
    draws = {tuple(ts.with_split(0.4, seed=s).split) for s in range(20)}
    assert len(draws) > 1 and all(sum(d) == 3 for d in draws)  # 2 train, 3 test, placed by the seed
    assert (ts.with_split(1.0).split == 0).all() and (ts.with_split(0.0).split == 1).all()
    assert a.attrs["train_fraction"] == 0.7 and a.attrs["split_seed"] == 1
    from barn_nav.maps import TaskError

    with pytest.raises(TaskError, match=r"\[0, 1\]"):
        ts.with_split(1.2)
