"""`gcl bench`: the env benchmark steps the training env stack and reports real figures."""

from __future__ import annotations

import json
import subprocess
import sys

import torch

from barn_nav.bench import random_actions
from gcl.cli import main


def test_bench_env_reports_positive_throughput(capsys):
    assert main(["bench", "env", "--backend", "mujoco", "--num-envs", "2", "--steps", "3", "--no-reference",
                 "--json"]) == 0
    (result,) = json.loads(capsys.readouterr().out)
    assert result["name"] == "env" and result["backend"] == "mujoco" and result["num_envs"] == 2
    assert result["steps"] == 3 and result["steps_per_s"] > 0 and result["run_s"] > 0
    assert result["check_actions"] is True
    assert main(["bench", "env", "--backend", "mujoco", "--num-envs", "2", "--steps", "3", "--no-reference",
                 "--no-action-check"]) == 0
    assert "env, no action check" in capsys.readouterr().out


def test_random_actions_fill_the_action_spec_without_reading_the_device(host_reads):
    from barn_nav.env import BarnNavEnv

    env = BarnNavEnv(num_envs=64, backend="mujoco")
    draw = random_actions(env)
    with host_reads() as counter:
        actions = torch.stack([draw() for _ in range(50)])
    assert counter.count == 0  # TorchRL's Bounded.rand reads two values per draw
    low, high = env.action_spec.space.low, env.action_spec.space.high
    assert actions.shape == (50, 64, 2) and (actions >= low).all() and (actions <= high).all()
    spread = (actions.amax((0, 1)) - actions.amin((0, 1))) / (high[0] - low[0])
    assert (spread > 0.95).all() and env.action_spec.is_in(actions[0])


def test_bench_env_times_each_size_and_the_reference_beside_it(capfd, taskset_path):
    # a small task pool: an mjx env prepares its pool's route fields first (the default's 210 take ~10 s here)
    assert main(["bench", "env", "--backend", "mjx", "--device", "cpu", "--tasks", str(taskset_path),
                 "--num-envs", "2", "3", "--steps", "2",
                 "--warmup-steps", "1", "--reference-steps", "1", "--reference-warmup-steps", "0",
                 "--reference-substeps", "1", "--reference-max-envs", "2", "--reference-batch", "1", "--json"]) == 0
    # capfd: what the spawned benchmark processes print (mujoco.mjx does on import) must not reach the JSON
    rows = [(r["name"], r["num_envs"], r["batch"], r["substeps"], r["warmup_steps"])
            for r in json.loads(capfd.readouterr().out)]
    # no reference above --reference-max-envs; its 2 worlds are stepped as 2 sub-batches of 1 (of one
    # shape, so the reference's step compiles once)
    assert rows == [("env", 2, None, None, 1), ("reference", 2, 1, 1, 0), ("env", 3, None, None, 1)]
    assert main(["bench", "env", "--backend", "mujoco", "--num-envs", "2", "--steps", "2", "--no-reference"]) == 0
    table = capfd.readouterr().out.splitlines()
    assert table[0].endswith("env / this") and table[2].endswith("1.00x")
    assert main(["bench", "env", "--num-envs", "2", "--steps", "2", "--reference-substeps", "0"]) == 2
    assert "--reference-substeps" in capfd.readouterr().err


def test_bench_reference_compiles_its_step_once_and_defaults_to_the_env_substeps(caplog):
    import jax

    from barn_nav.sim.config import SimConfig
    from barn_nav.bench import bench_reference

    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level("WARNING"):
            result = bench_reference(num_envs=2, steps=2, warmup_steps=0)
    finally:
        jax.config.update("jax_log_compiles", False)
    # the first call compiles; the timed ones reuse it (uncommitted first inputs used to compile again)
    assert sum("Compiling jit(step)" in r.getMessage() for r in caplog.records) == 1
    assert result.substeps == SimConfig().substeps and result.steps_per_s > 0


def test_bench_parts_times_each_piece_of_an_mjx_step(capsys, taskset_path):
    assert main(["bench", "parts", "--backend", "mjx", "--device", "cpu", "--tasks", str(taskset_path),
                 "--num-envs", "4", "--reps", "1", "--json"]) == 0
    parts = {p["part"]: p for p in json.loads(capsys.readouterr().out)}
    assert {"stack.step_and_maybe_reset (CurriculumEnv)", "env.step_and_maybe_reset", "env.step (no reset)",
            "backend.step_and_reset", "backend.step", "jitted JAX step", "jitted JAX step + restarts on pool tasks",
            "  lidar scan (1 per step; every cylinder, XLA)", "  footprint collision (1 of 3 per step; near lattice cells)",
            "  footprint collision against every cylinder", "  lattice occupancy (1 per step)",
            "  route distance lookup (1 of 2 per step)", "backend.reset of 1 envs",
            "env.reset of 1 envs (TorchRL partial reset)", "reset_rows, 4 rows, cached fields", "reset_rows, 4 rows, computed fields",
            "route cache lookup, 4 rows"} == set(parts)
    assert all(p["ms"] > 0 and p["steps_per_s"] > 0 for p in parts.values())
    # the route field is the expensive part of a reset: cached fields skip it
    assert parts["reset_rows, 4 rows, cached fields"]["ms"] < parts["reset_rows, 4 rows, computed fields"]["ms"]


def test_bench_maps_reports_generation_rate(capsys):
    assert main(["bench", "maps", "--n", "200", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["maps"] == 200 and result["maps_per_s"] > 0


def test_bench_rejects_a_bad_size(capsys):
    assert main(["bench", "env", "--num-envs", "0", "--steps", "3", "--no-reference"]) == 2
    assert "at least 1" in capsys.readouterr().err


def test_bench_train_times_real_iterations_and_leaves_no_run_behind(tmp_path):
    # a fresh process on the mjx backend: mujoco.mjx prints on its first import (its optional warp
    # backend is missing here), and --json's stdout must still be the JSON alone
    done = subprocess.run([sys.executable, "-m", "gcl", "bench", "train", "--iterations", "1", "--warmup", "0",
                           "--profile", "5", "--json", "preset=smoke", "env.backend=mjx", "trainer.frames_per_env=4",
                           "env.num_envs=4"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout)
    assert result["method"] == "base_rl" and result["backend"] == "mjx" and result["num_envs"] == 4
    assert result["frames_per_iteration"] == 16 and result["iterations"] == 1
    assert 0 < result["collect_s"] < result["iteration_s"] and result["update_s"] > 0
    assert result["train_steps_per_s"] < result["collect_steps_per_s"]
    assert "function calls" in result["profile"]
    assert not any(tmp_path.iterdir())  # the throw-away run directory is gone


def test_bench_train_rejects_a_bad_override(capsys):
    assert main(["bench", "train", "--iterations", "1", "preset=smoke", "trainer.no_such_key=1"]) == 2
    assert "no_such_key" in capsys.readouterr().err


def test_bench_sim_settings_reach_the_env_and_bad_ones_are_refused(capsys):
    assert main(["bench", "env", "--backend", "mujoco", "--num-envs", "2", "--steps", "2", "--no-reference",
                 "--sim", "fov_deg=180", "--sim", "max_range=5", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["steps_per_s"] > 0
    # a speed setting is no SimConfig field: which lidar runs is chosen per platform in code
    assert main(["bench", "env", "--backend", "mujoco", "--num-envs", "2", "--steps", "2", "--sim", "lidar_chunk=0"]) == 2
    assert "unknown key 'lidar_chunk'" in capsys.readouterr().err
    assert main(["bench", "parts", "--backend", "mujoco", "--num-envs", "2", "--sim", "max_range"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err


def test_ppo_update_benchmark_builds_its_specs_on_the_device_it_times(load_script):
    # every leaf of the observation spec on the device asked for (CUDA refused a CPU leaf in a
    # device Composite); "meta" stands for a device that is not the CPU
    specs = load_script("benchmarks/ppo_update.py").BarnSpecs(3, torch.device("meta"))
    assert {leaf.device.type for leaf in specs.observation_spec.values()} == {"meta"}
    assert specs.action_spec.device.type == "meta" and specs.observation_spec.shape == (3,)


def test_ppo_update_benchmark_times_a_real_update_per_seed_count(capsys, load_script):
    script = load_script("benchmarks/ppo_update.py")
    assert script.main(["--seeds", "1", "2", "--envs", "4", "--steps", "4", "--minibatch", "8", "--epochs", "1",
                        "--reps", "1", "--device", "cpu", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["seeds"] for r in rows] == [1, 2]
    assert all(r["gradient_steps"] == 2 and r["update_s"] > 0 and r["transitions_per_s"] > 0 for r in rows)


def test_ppo_update_benchmark_times_the_step_under_bf16_autocast(capsys, load_script):
    script = load_script("benchmarks/ppo_update.py")
    assert script.main(["--seeds", "1", "--envs", "4", "--steps", "4", "--minibatch", "8", "--epochs", "1",
                        "--reps", "1", "--device", "cpu", "--autocast", "bf16", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["autocast"] == "bf16" and out["rows"][0]["gradient_steps"] == 2


def test_ppo_update_benchmark_profiles_one_more_update(capsys, load_script):
    # on the CPU the profile lists the update's top-level operators: the convolutions' and the
    # optimiser's among them, their calls summing to the count reported
    script = load_script("benchmarks/ppo_update.py")
    assert script.main(["--seeds", "1", "--envs", "4", "--steps", "4", "--minibatch", "8", "--epochs", "1",
                        "--reps", "1", "--device", "cpu", "--profile", "500", "--json"]) == 0
    prof = json.loads(capsys.readouterr().out)["rows"][0]["profile"]
    names = {entry["name"] for entry in prof["top"]}
    assert "aten::conv1d" in names and any(name.startswith("Optimizer.step") for name in names)
    assert sum(entry["calls"] for entry in prof["top"]) == prof["calls"] > 0
    assert 0 < prof["total_ms"] and 0 < prof["wall_ms"]
