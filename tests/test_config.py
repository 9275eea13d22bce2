"""The typed config tree: every leaf refuses bad values through the CLI with one line, status 2, nothing written.

The leaves are found by walking the dataclasses of :mod:`gcl.config` (none is listed by hand); each
leaf's bad values are drawn (hypothesis) from its type and its ``setting(...)`` rule: a wrong type,
an empty value, and zero, negative or other values outside its range or choices.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import tempfile
import types
import typing
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from barn_nav.sim.config import BOUNDS
from gcl.cli import main as gcl_main
from gcl.config import Config, VAERunConfig, compose, load, to_yaml, validate
from gcl.errors import UserError

#: words OmegaConf or Hydra's override grammar read as something other than a string
RESERVED = {"true", "false", "null", "none", "nan", "inf", "infinity", "yes", "no", "on", "off", "y", "n"}


@dataclasses.dataclass(frozen=True)
class Leaf:
    """A leaf of the config tree: its key, scalar type, whether it is a sequence or optional, its rule."""

    key: str
    scalar: type
    sequence: bool
    optional: bool
    rule: dict


def leaves(cls: type, prefix: str = "") -> list[Leaf]:
    """Every leaf under dataclass ``cls``, found from its fields and their type hints."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            out += leaves(hint, f"{prefix}{f.name}.")
            continue
        args = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, types.UnionType) else (hint,)
        optional = type(None) in args
        (base,) = [a for a in args if a is not type(None)]
        sequence = typing.get_origin(base) is tuple
        scalar = typing.get_args(base)[0] if sequence else base
        assert scalar in (int, float, bool, str), (f"{prefix}{f.name}", hint)
        out.append(Leaf(f"{prefix}{f.name}", scalar, sequence, optional, dict(f.metadata)))
    return out


def words(exclude=()) -> st.SearchStrategy[str]:
    return st.from_regex(r"\A[a-z][a-z_]{0,7}\Z").filter(lambda w: w not in RESERVED and w not in exclude)


def number(value) -> str:
    return repr(float(value)) if isinstance(value, float) else str(value)


def outside(value, rule: dict) -> bool:
    """``value`` breaks a bound of ``rule``."""
    return any(not test(value, rule[name]) for name, (test, _) in BOUNDS.items() if name in rule)


def out_of_range(scalar: type, rule: dict) -> list[st.SearchStrategy]:
    """Numbers outside the bounds of ``rule`` (zero and -1 among them where they are outside)."""
    make = st.integers if scalar is int else (lambda **kw: st.floats(allow_nan=False, allow_infinity=False, **kw))
    found = []
    for name, bound in rule.items():
        if name == "gt":
            found.append(make(max_value=bound))
        elif name == "ge":
            found.append(make(max_value=bound - 1) if scalar is int else make(max_value=bound, exclude_max=True))
        elif name == "lt":
            found.append(make(min_value=bound))
        elif name == "le":
            found.append(make(min_value=bound + 1) if scalar is int else make(min_value=bound, exclude_min=True))
    found += [st.just(v) for v in (0, -1) if outside(v, rule)]
    return found


def bad_values(leaf: Leaf) -> st.SearchStrategy[str]:
    """Override values (the text after ``key=``) that ``leaf`` must refuse."""
    choices = leaf.rule.get("choices")
    kinds: list[st.SearchStrategy[str]] = [st.just("")]  # empty
    if leaf.sequence:
        kinds.append(st.just("[]"))
        kinds.append(words().map(str))  # not a list
        if leaf.scalar in (int, float):
            kinds.append(words().map(lambda w: f"[{w}]"))
            element = st.one_of(*out_of_range(leaf.scalar, leaf.rule)) if out_of_range(leaf.scalar, leaf.rule) else None
            if element is not None:
                kinds.append(element.map(lambda v: f"[{number(v)}]"))
            if "length" in leaf.rule:
                n = leaf.rule["length"]
                kinds.append(st.integers(1, 6).filter(lambda k: k != n).map(lambda k: "[" + ",".join(["1"] * k) + "]"))
    elif leaf.scalar is str:
        kinds.append(st.just("[a,b]"))  # a list is not a string
        if choices is not None:
            kinds.append(words(exclude=choices))
    elif leaf.scalar is bool:
        kinds.append(words())
    else:
        kinds.append(words())
        kinds.append(st.just("[1]"))
        if leaf.scalar is int:
            kinds.append(st.floats(0.1, 100).filter(lambda v: not v.is_integer()).map(repr))
        kinds += [s.map(number) for s in out_of_range(leaf.scalar, leaf.rule)]
    return st.one_of(*kinds)


def run_cli(argv: list[str], cwd: Path) -> tuple[int, str, str]:
    """``gcl <argv>`` in-process from directory ``cwd``: its status, stdout and stderr."""
    out, err, here = io.StringIO(), io.StringIO(), os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = gcl_main(argv)
    finally:
        os.chdir(here)
    return rc, out.getvalue(), err.getvalue()


def assert_refused(argv: list[str], cwd: Path) -> str:
    """``gcl <argv>`` prints one line ``gcl: error: ...``, exits 2 and leaves ``cwd`` empty; the line."""
    rc, _, err = run_cli(argv, cwd)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("gcl: error: "), (argv, rc, err)
    assert not any(cwd.iterdir()), (argv, sorted(cwd.iterdir()))
    return lines[0]


#: sizes that keep a run tiny, given before the value under test (which wins): should a bad value ever
#: slip through, the test fails after a second of training rather than running a preset
TINY_TRAIN = ["trainer.iterations=1", "trainer.final_test=false", "trainer.eval_interval=0", "trainer.progress_bar=false",
              "env.num_envs=1", "trainer.frames_per_env=2", "model.hidden=[4]", "model.conv_channels=[2]"]
TINY_VAE = ["data.source=generated", "data.n_per_pair=1", "data.fill_probs=[0.2]", "data.smooth_iters=[3]",
            "train.epochs=1", "model.channels=[2,2,2]", "eval.num_prior=2"]
TRAIN_LEAVES = leaves(Config)
VAE_LEAVES = leaves(VAERunConfig)
TREE = settings(max_examples=1, deadline=None, database=None, suppress_health_check=list(HealthCheck))


def test_the_tree_is_walked():
    keys = {leaf.key for leaf in TRAIN_LEAVES}
    assert {"ppo.lr", "trainer.iterations", "env.num_envs", "env.sim.max_range", "env.reward.progress_distance",
            "method.teacher.ppo.lr", "method.ordered.end_fraction", "compile.mode", "logger.backend"} <= keys
    assert {"data.fill_probs", "model.channels", "train.epochs", "eval.num_prior", "out"} <= {l.key for l in VAE_LEAVES}
    assert len(TRAIN_LEAVES) > 100


@pytest.mark.parametrize("leaf", TRAIN_LEAVES, ids=lambda leaf: leaf.key)
@TREE
@given(data=st.data())
def test_every_train_leaf_refuses_bad_values(leaf, data):
    value = data.draw(bad_values(leaf), label=leaf.key)
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        where = [] if leaf.key == "run_dir" else [f"run_dir={cwd / 'run'}"]
        assert_refused(["train", *TINY_TRAIN, f"runs_root={cwd / 'runs'}", *where, f"{leaf.key}={value}"], cwd)


@pytest.mark.parametrize("leaf", VAE_LEAVES, ids=lambda leaf: leaf.key)
@TREE
@given(data=st.data())
def test_every_vae_leaf_refuses_bad_values(leaf, data):
    value = data.draw(bad_values(leaf), label=leaf.key)
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        where = [] if leaf.key == "out" else [f"out={cwd / 'vae.pt'}"]
        assert_refused(["vae", "train", *TINY_VAE, *where, f"{leaf.key}={value}"], cwd)


@pytest.mark.parametrize("override", [
    "ppo.lr=abc", "ppo.lr=-1", "trainer.iterations=abc", "trainer.iterations=0", "trainer.iterations=-1",
    "env.num_envs=0", "model.hidden=abc", "trainer.no_such_key=1", "no_such_block.x=1", "+trainer.extra=1",
])
def test_the_known_bad_overrides_are_refused(override, tmp_path):
    line = assert_refused(["train", *TINY_TRAIN, f"run_dir={tmp_path / 'run'}", override], tmp_path)
    assert override.split("=")[0].lstrip("+").split(".")[-1] in line


def test_cfg_job_hydra_and_info_are_hydras(tmp_path):
    rc, out, err = run_cli(["train", "method=gcl", "--cfg", "job"], tmp_path)
    job = yaml.safe_load(out)
    assert rc == 0 and job["method"]["name"] == "gcl" and job["method"]["teacher"]["ppo"]["lr"] == 1e-4
    assert job["model"]["lidar_max_range"] == "${env.sim.max_range}"  # --cfg shows the config unresolved
    rc, out, _ = run_cli(["train", "--cfg", "hydra"], tmp_path)
    assert rc == 0 and yaml.safe_load(out)["hydra"]["run"]["dir"] == "."
    rc, out, _ = run_cli(["train", "--cfg", "all", "preset=fast"], tmp_path)
    assert rc == 0 and {"hydra", "env"} <= set(yaml.safe_load(out)) and "backend: mjx" in out
    rc, out, _ = run_cli(["train", "--info", "defaults"], tmp_path)
    assert rc == 0 and "method/base_rl" in out and "preset/auto" in out
    rc, out, _ = run_cli(["train", "--info"], tmp_path)
    assert rc == 0 and "Config search path" in out
    rc, out, _ = run_cli(["train", "--help"], tmp_path)
    assert rc == 0 and "usage: gcl train" in out and "method: base_rl" in out
    assert not any(tmp_path.iterdir())


def test_auto_preset_is_smoke_on_the_cpu():
    import torch

    if torch.cuda.is_available():
        pytest.skip("CUDA is available: preset=auto is fast")
    auto, smoke, explicit = (validate(compose(o)) for o in ([], ["preset=smoke"], ["preset=auto"]))
    assert auto == smoke == explicit and auto.trainer.iterations == 60 and auto.env.backend == "mujoco"


def test_values_arrive_typed_and_checked():
    cfg = validate(compose(["preset=paper", "method=clutr", "env.sim.max_range=6", "model.hidden=[8,8]"]))
    assert cfg.env.backend == "mjx" and cfg.trainer.iterations == 5000 and isinstance(cfg.trainer.iterations, int)
    assert cfg.method.teacher.state == "constant" and cfg.method.epsilon == 0.0 and cfg.method.antagonist
    assert cfg.method.teacher.ppo.epochs == 10 and cfg.ppo.epochs == 5  # the teacher's PPO is its own
    assert cfg.model.lidar_max_range == 6.0 and cfg.model.hidden == (8, 8)
    hash(cfg.env.sim)  # JAX takes the simulator's config as a static argument
    with pytest.raises(UserError, match=r"invalid method.ordered.end_fraction=0.1: must be >= start_fraction"):
        validate(compose(["method=manual_cl", "method.ordered.end_fraction=0.1"]))
    with pytest.raises(UserError, match=r"invalid method.antagonist=False: the teacher's reward is regret"):
        validate(compose(["method=gcl", "method.antagonist=false"]))


def test_a_saved_config_loads_back_to_the_same_tree(tmp_path):
    cfg = validate(compose(["method=gcl", "seed=3", "env.sim.time_limit_s=12.5"]))
    (tmp_path / "config.yaml").write_text(to_yaml(cfg))
    assert load(tmp_path / "config.yaml") == cfg
    (tmp_path / "bad.yaml").write_text("ppo:\n  lr: -2\n")
    with pytest.raises(UserError, match=r"bad.yaml: invalid ppo.lr=-2.0: must be > 0"):
        load(tmp_path / "bad.yaml")
    (tmp_path / "old.yaml").write_text("trainer:\n  gone: 1\n")
    with pytest.raises(UserError, match=r"old.yaml: bad config at trainer.gone"):
        load(tmp_path / "old.yaml")


def test_every_default_is_written_once():
    """The YAML files only choose and override: no value there equals the one it overrides."""
    base = validate(compose(["preset=smoke"]))
    for name in ("gcl", "manual_cl"):
        with open(Path(__file__).resolve().parents[1] / "configs" / "method" / f"{name}.yaml") as fh:
            node = yaml.safe_load(fh)

        def walk(values, defaults, key):
            for k, v in values.items():
                if k == "defaults":
                    continue
                if isinstance(v, dict):
                    walk(v, getattr(defaults, k), f"{key}.{k}")
                else:
                    assert v != getattr(defaults, k), f"configs/method/{name}.yaml repeats the default {key}.{k}={v}"

        walk(node, base.method, "method")
