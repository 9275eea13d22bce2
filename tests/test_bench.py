"""`gcl bench`: the env benchmark runs through the TorchRL API and reports real figures."""

from __future__ import annotations

import json

from gcl.cli import main


def test_bench_env_reports_positive_throughput(capsys):
    assert main(["bench", "env", "--backend", "mujoco", "--num-envs", "2", "--steps", "3", "--no-reference",
                 "--json"]) == 0
    (result,) = json.loads(capsys.readouterr().out)
    assert result["name"] == "env" and result["backend"] == "mujoco" and result["num_envs"] == 2
    assert result["steps"] == 3 and result["steps_per_s"] > 0 and result["run_s"] > 0


def test_bench_maps_reports_generation_rate(capsys):
    assert main(["bench", "maps", "--n", "200", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["maps"] == 200 and result["maps_per_s"] > 0


def test_bench_rejects_a_bad_size(capsys):
    assert main(["bench", "env", "--num-envs", "0", "--steps", "3", "--no-reference"]) == 2
    assert "at least 1" in capsys.readouterr().err
