"""The config tree of ``gcl train`` and ``gcl vae train``: typed, every default in one place.

Each block of a config is a frozen dataclass that states its fields' types, defaults and valid
values (``setting(default, gt=0)``, :func:`barn_nav.sim.config.setting`)::

    Config                        gcl train (configs/config.yaml)
      seed, run_dir, runs_root, resume
      method    MethodConfig      gcl.curriculum.methods: sampler, epsilon, ...
                  ordered OrderedWindowConfig, vae VAEDecoderConfig, log CurriculumLogConfig,
                  teacher TeacherConfig (gcl.teacher) with its own ppo PPOConfig
      env       EnvConfig         backend, num_envs, ...; sim SimConfig, reward RewardConfig
                                  (barn_nav.sim.config, the simulator's own)
      model     ModelConfig       gcl.models
      ppo       PPOConfig         gcl.ppo
      compile   CompileConfig
      trainer   TrainerConfig
      logger    LoggerConfig      gcl.logging
    VAERunConfig                  gcl vae train (configs/vae.yaml, recipes configs/vae/*.yaml)
      data VAEDataConfig, model VAEConfig and train VAETrainConfig (gcl.vae), eval VAEEvalConfig,
      calibrate_threshold, out, torch_threads

How a config is read:

1. :func:`register` stores both roots in Hydra's ConfigStore as structured configs
   (``gcl_train``, ``gcl_vae``). The YAML files start from them and only choose config groups
   and override values (``configs/method/gcl.yaml`` sets what GCL changes of Base RL's
   defaults). While Hydra composes, OmegaConf's typing rejects a value of the wrong type and a
   key the dataclasses do not have.
2. :func:`build` (:func:`validate` for the root) is the one validation pass: it constructs the
   dataclasses bottom-up, and each one's ``__post_init__`` checks its fields' ranges and
   choices (:func:`barn_nav.sim.config.check_fields`) and the rules between its fields. A bad
   value raises :class:`~gcl.errors.UserError` naming its full key, e.g.
   ``invalid ppo.lr=-1.0: must be > 0``. :class:`gcl.trainer.Trainer` validates before it
   writes anything.
3. The code gets the typed objects: ``cfg.trainer.iterations`` is an ``int``, ``cfg.ppo`` a
   :class:`~gcl.ppo.PPOConfig`.

``preset=auto`` (the default) is the config ``preset/auto`` that :func:`register` stores: a
defaults list naming :func:`auto_preset`'s choice, ``fast`` when CUDA is available, else
``smoke``, made in the process that composes (``gcl train``, each job of a launcher, the
compose API of :func:`compose`).

To add a config value: add a field ``name: type = setting(default, ge=...)`` to the dataclass
of its block, read it as ``cfg.<block>.name``; a YAML file or ``key=value`` overrides it.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import sys
import typing
from pathlib import Path
from typing import Any, Callable

import torch
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from barn_nav.maps.paths import ROUTE_INFLATION
from barn_nav.sim import BACKENDS
from barn_nav.sim.config import RewardConfig, SettingError, SimConfig, check_fields, setting
from gcl.curriculum.methods import MethodConfig
from gcl.errors import UserError
from gcl.logging import LoggerConfig
from gcl.models import ModelConfig
from gcl.ppo import AUTOCAST_DTYPES, PPOConfig
from gcl.resources import config_path
from gcl.vae import VAEConfig, VAETrainConfig

#: the modes ``torch.compile`` takes
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")

#: Hydra's output directories of both apps (the config ``hydra/output/gcl``): a run's is the working
#: directory, where Hydra writes nothing (gcl makes its own run directory; the primary configs set
#: ``hydra.output_subdir: null``); a sweep's jobs go to ``<runs_root>/multirun/<date>_<time>/<job number>``
HYDRA_OUTPUT = {
    "run": {"dir": "."},
    "sweep": {"dir": "${oc.select:runs_root,runs}/multirun/${now:%Y%m%d_%H%M%S}", "subdir": "${hydra.job.num}"},
}


# -------------------------------------------------------------- gcl train
@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The BARN navigation environment of a run (:class:`barn_nav.env.BarnNavEnv`).

    Attributes:
        backend: ``mujoco`` (CPU, one MjData per env) or ``mjx`` (JAX, GPU).
        device: a torch device (``cuda:1``); ``None``: the backend's default (mjx on CUDA when present).
        num_envs: task slots M = student envs (an antagonist, if the method has one, adds M more).
        taskset: a task file (``.npz``); ``None``: ``barn_nav.maps.dataset.default_taskset()``.
        val_fraction: fixed share of the train split held out for validation.
        val_seed: picks the validation maps (independent of the run seed).
        check_actions: :class:`~barn_nav.env.BarnNavEnv` raises on out-of-spec actions.
        train_time_limit_s: training episodes' time limit (s); ``None``: ``sim.time_limit_s``.
            Evaluation always uses ``sim.time_limit_s`` (BARN: 100 s).
        sim: physics, sensor and episode settings.
        reward: the per-step reward's weights.
    """

    backend: str = setting("mujoco", choices=tuple(BACKENDS))
    device: str | None = None
    num_envs: int = setting(8, ge=1)
    taskset: str | None = None
    val_fraction: float = setting(0.1, ge=0, lt=1)
    val_seed: int = setting(0, ge=0)
    check_actions: bool = True
    train_time_limit_s: float | None = setting(None, gt=0)
    sim: SimConfig = SimConfig()
    reward: RewardConfig = RewardConfig()

    def __post_init__(self):
        check_fields(self)
        if self.device is not None:
            try:
                torch.device(self.device)
            except RuntimeError:
                raise SettingError("device", self.device, "is not a torch device (cpu, cuda, cuda:1 ...)") from None
        if self.train_time_limit_s is not None and self.train_time_limit_s < self.sim.control_dt:
            raise SettingError("train_time_limit_s", self.train_time_limit_s,
                               f"must be >= sim.control_dt ({self.sim.control_dt})")


@dataclasses.dataclass(frozen=True)
class TrainerConfig:
    """The training loop (:class:`gcl.trainer.Trainer`); the presets set its sizes.

    Attributes:
        iterations: PPO iterations ("training epochs" in the paper).
        time_budget_s: stop after this much training wall time (s): the run saves its checkpoints and
            stops unfinished (no final test; ``resume=`` continues it). Schedules follow
            ``iterations`` only, never wall time. ``None``: no limit.
        frames_per_env: rollout steps per env per iteration (T).
        eval_interval: iterations between validation evaluations; 0: never.
        eval_max_maps: validate on at most this many validation maps (``None``: all).
        eval_episodes_per_map: episodes per map of the validation and test evaluations.
        checkpoint_interval: iterations between checkpoints; 0: only at the end (and on a signal).
        final_test: evaluate on the test split when the run completes.
        snapshot_tasks: tasks per picture at 25/50/75/100% of training.
        progress_bar: show a tqdm bar.
        torch_threads: ``torch.set_num_threads``; ``None`` leaves torch's default.
        overlap_curriculum: run the curricula's update (teachers' PPO updates, decodes, the restarts
            of the envs given new tasks) in a second thread while the agents' PPO updates run, from
            the second iteration of a process on (when every CUDA graph of the updates is captured).
            The two touch no common state, so what is computed does not change.
    """

    iterations: int = setting(100, ge=1)
    time_budget_s: float | None = setting(None, gt=0)
    frames_per_env: int = setting(64, ge=1)
    eval_interval: int = setting(10, ge=0)
    eval_max_maps: int | None = setting(None, ge=1)
    eval_episodes_per_map: int = setting(1, ge=1)
    checkpoint_interval: int = setting(10, ge=0)
    final_test: bool = True
    snapshot_tasks: int = setting(16, ge=1)
    progress_bar: bool = True
    torch_threads: int | None = setting(None, ge=1)
    overlap_curriculum: bool = False

    def __post_init__(self):
        check_fields(self)


@dataclasses.dataclass(frozen=True)
class CompileConfig:
    """``torch.compile`` of the hot loops (as in TorchRL's ``sota-implementations``); all off by
    default, since the first iteration then pays the compile time (``docs/training.md``).

    Attributes:
        update: compile each agent's PPO minibatch step: loss, backward, clip and Adam
            (:class:`~gcl.ppo.PPOAgent` ``compile=``). On an H100 it takes about 16% off a one-seed
            update for about 39 s more warm-up a process, which pays after some 1,000 iterations
            (``docs/training.md``); off in every preset.
        policy: compile the collection's policy network (:func:`gcl.env_stack.collection_policy`); not
            with ``cudagraphs``.
        mode: ``torch.compile`` mode (``None``: torch's default; ``"reduce-overhead"`` adds CUDA graphs).
        backend: ``torch.compile`` backend (``"inductor"``; ``"aot_eager"`` traces without generating code).
        cudagraphs: replay as CUDA graphs each agent's PPO minibatch step (tensordict's
            ``CudaGraphModule``) and, per collection step, the policy's network with its sampling and each
            curriculum's bookkeeping (:class:`~gcl.cuda_graphs.GraphedFunction`); CUDA only.
        autocast: run each agent's PPO minibatch loss (and so its backward) under ``torch.autocast`` in
            this dtype (``bf16``); ``None``: float32. Parameters, Adam and the collection's policy stay
            float32. It changes the arithmetic.
        tf32: float32 matrix products on the GPU's TF32 tensor cores
            (``torch.backends.cuda.matmul.allow_tf32``, set for the process when the trainer is built;
            cuDNN's convolutions use TF32 by torch's default already); CUDA only. It changes the
            arithmetic (10-bit mantissas in the products).
    """

    update: bool = False
    policy: bool = False
    mode: str | None = setting(None, choices=COMPILE_MODES)
    backend: str = "inductor"
    cudagraphs: bool = False
    autocast: str | None = setting(None, choices=tuple(AUTOCAST_DTYPES))
    tf32: bool = False

    def __post_init__(self):
        check_fields(self)
        backends = torch.compiler.list_backends(exclude_tags=())
        if self.backend not in backends:
            raise SettingError("backend", self.backend, f"must be one of {', '.join(backends)}")
        if self.policy and self.cudagraphs:  # the compiled policy under CUDA-graph capture: a NaN PPO loss
            raise SettingError("policy", self.policy, "cannot be combined with compile.cudagraphs=true (the compiled "
                               "policy replayed as a CUDA graph gave a NaN PPO loss on an H200, docs/training.md); "
                               "choose one")

    def torch_compile_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``torch.compile``."""
        return {"backend": self.backend, **({"mode": self.mode} if self.mode else {})}


@dataclasses.dataclass(frozen=True)
class Config:
    """``gcl train``'s config (``configs/config.yaml``; ``gcl train --cfg job`` prints it).

    Attributes:
        seed: seeds the run (weights, curriculum, env).
        seeds: train these seeds together in one process, as a batch (one run directory each,
            ``<run_dir>/s<seed>``); ``None``: the one ``seed``.
        run_dir: where the new run goes; it must not exist. ``None``:
            ``<runs_root>/<date>_<time>_<method>_s<seed>``.
        runs_root: parent of default-named run directories (and of ``multirun/`` sweeps).
        resume: a run directory to continue with its saved config (give no other overrides).
        method: the curriculum method (``method=`` chooses one of ``configs/method/``).
        env, model, ppo, compile, trainer, logger: see their classes.
    """

    seed: int = setting(0, ge=0)
    seeds: tuple[int, ...] | None = setting(None, ge=0)
    run_dir: str | None = None
    runs_root: str = "runs"
    resume: str | None = None
    method: MethodConfig = MethodConfig()
    env: EnvConfig = EnvConfig()
    model: ModelConfig = ModelConfig()
    ppo: PPOConfig = PPOConfig()
    compile: CompileConfig = CompileConfig()
    trainer: TrainerConfig = TrainerConfig()
    logger: LoggerConfig = LoggerConfig()

    def __post_init__(self):
        check_fields(self)
        if self.seeds is not None and (not self.seeds or len(set(self.seeds)) != len(self.seeds)):
            raise SettingError("seeds", list(self.seeds), "must be distinct seeds, at least one")
        cuda_only = [name for name in ("cudagraphs", "tf32") if getattr(self.compile, name)]
        if cuda_only:
            from barn_nav.env import default_device

            device = torch.device(self.env.device) if self.env.device else default_device(self.env.backend)
            if device.type != "cuda":
                raise SettingError(f"compile.{cuda_only[0]}", True, f"needs a CUDA device; the env runs on {device}")


# ---------------------------------------------------------- gcl vae train
@dataclasses.dataclass(frozen=True)
class VAEDataConfig:
    """The task VAE's training tasks (:func:`gcl.cli.vae.training_grids`).

    Attributes:
        source: ``real``: the maps a training run trains on (:func:`gcl.vae.real_training_tasks`: the
            train split of ``taskset`` minus the validation maps); ``generated``: tasks from
            barn_nav's generator over the grid ``fill_probs`` x ``smooth_iters`` (CLUTR's
            "simulated" tasks).
        taskset: a ``.npz`` task file (``gcl maps ...``); ``None``: barn_nav's default task set.
        val_fraction, val_seed: the validation maps a training run holds out of the train split
            (``env.val_fraction``, ``env.val_seed`` of :class:`EnvConfig`, whose defaults these are),
            which a real VAE never trains on.
        seed: the generator's seed (the default task set is generated from other seeds).
        fill_probs: the generator's obstacle fill probabilities.
        smooth_iters: the generator's cellular-automaton smoothing iterations.
        n_per_pair: generated tasks per (fill probability, smoothing) pair.
        inflation: lattice cells a generated task's route must keep clear of obstacles
            (:data:`barn_nav.maps.paths.ROUTE_INFLATION` is BARN's rule).
    """

    source: str = setting("real", choices=("real", "generated"))
    taskset: str | None = None
    val_fraction: float = setting(EnvConfig.val_fraction, ge=0, lt=1)
    val_seed: int = setting(EnvConfig.val_seed, ge=0)
    seed: int = setting(1000, ge=0)
    fill_probs: tuple[float, ...] = setting((0.05, 0.10, 0.15, 0.20, 0.25, 0.30), ge=0, le=1)
    smooth_iters: tuple[int, ...] = setting((1, 2, 3, 4, 5), ge=0)
    n_per_pair: int = setting(20, ge=1)
    inflation: int = setting(ROUTE_INFLATION, ge=0)

    def __post_init__(self):
        check_fields(self)


@dataclasses.dataclass(frozen=True)
class VAEEvalConfig:
    """The quality check after training (:func:`gcl.vae.evaluate_vae`): ``num_prior`` prior samples
    for the density / path-length check and the threshold calibration, drawn with ``seed``."""

    num_prior: int = setting(512, ge=1)
    seed: int = setting(0, ge=0)

    def __post_init__(self):
        check_fields(self)


@dataclasses.dataclass(frozen=True)
class VAERunConfig:
    """``gcl vae train``'s config (``configs/vae.yaml``; its defaults are the recipe ``configs/vae/real.yaml``,
    ``--config generated`` chooses the other).

    Attributes:
        data: the training tasks.
        model: the VAE's architecture (paper Table I: latent size 32).
        train: its optimisation.
        calibrate_threshold: match the mean obstacle density of prior decodes to the training
            tasks' (:func:`gcl.vae.calibrate_threshold`); ``False`` keeps the 0.5 threshold.
        eval: the quality check.
        out: where the checkpoint goes.
        torch_threads: ``torch.set_num_threads`` for training (1 is fastest for this small net on a
            shared CPU); ``None``: torch's default.
    """

    data: VAEDataConfig = VAEDataConfig()
    model: VAEConfig = VAEConfig()
    train: VAETrainConfig = VAETrainConfig()
    calibrate_threshold: bool = True
    eval: VAEEvalConfig = VAEEvalConfig()
    out: str = "assets/vae_real.pt"
    torch_threads: int | None = setting(1, ge=1)

    def __post_init__(self):
        check_fields(self)


# ------------------------------------------------------------ the machinery
def auto_preset() -> str:
    """``preset=auto``'s choice: ``fast`` when a CUDA device is available, else ``smoke``."""
    return "fast" if torch.cuda.is_available() else "smoke"


def schema(cls: type) -> DictConfig:
    """``cls``'s defaults as a structured config whose values can be overridden.

    OmegaConf makes the node of a frozen dataclass read-only, which would refuse Hydra's overrides;
    the freezing belongs to the built objects (:func:`build`), not to the config being composed.
    """
    def writable(node) -> None:
        OmegaConf.set_readonly(node, None)
        for key in node if isinstance(node, DictConfig) else ():
            child = node[key]
            if isinstance(child, (DictConfig, ListConfig)):
                writable(child)

    node = OmegaConf.structured(cls)
    writable(node)
    return node


@functools.cache
def register() -> None:
    """Store the two roots, ``preset/auto`` and Hydra's output settings in Hydra's ConfigStore (once a process)."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    store.store(name="gcl_train", node=schema(Config))
    store.store(name="gcl_vae", node=schema(VAERunConfig))
    store.store(group="preset", name="auto", package="_global_", node={"defaults": [auto_preset()]})
    store.store(group="hydra/output", name="gcl", package="hydra", node=HYDRA_OUTPUT)


def error_line(exc: BaseException) -> str:
    """One line for a Hydra or OmegaConf error: Hydra's message, then its OmegaConf cause's first
    line (OmegaConf's further lines name its internal node types)."""
    def first(e) -> str:
        return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__

    if isinstance(exc, OmegaConfBaseException):
        return first(exc)
    text = " ".join(str(exc).split()).split(" Config search path:")[0]
    if isinstance(exc.__cause__, OmegaConfBaseException):
        text = f"{text.rstrip('.')}: {first(exc.__cause__)}"
    return text


def _construct(cls: type, node: DictConfig, path: str):
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(node) - set(hints))  # e.g. appended by an override `+trainer.extra=1`
    if unknown:
        raise UserError(f"unknown key {path}{unknown[0]} (the keys of {path.rstrip('.') or 'the config'}: "
                        f"{', '.join(f.name for f in dataclasses.fields(cls))})")
    values = {}
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            values[f.name] = _construct(hints[f.name], node[f.name], f"{path}{f.name}.")
        else:
            value = node[f.name]
            values[f.name] = tuple(value) if isinstance(value, ListConfig) else value
    try:
        return cls(**values)
    except SettingError as exc:
        raise UserError(f"invalid {path}{exc.key}={exc.value!r}: {exc.rule}") from None


def build(cls: type, node: Any, path: str = ""):
    """The checked ``cls`` settings of a config node (a composed config, a loaded YAML, a dict).

    ``node`` is merged into :func:`schema` ``(cls)`` (OmegaConf's typing: wrong types and unknown
    keys), then every dataclass is constructed bottom-up (each ``__post_init__`` checks its
    fields). ``path`` is the node's key in the whole config (``"model."``), for the messages.
    Errors raise :class:`~gcl.errors.UserError` naming the key.
    """
    try:
        if not (isinstance(node, DictConfig) and OmegaConf.get_type(node) is cls):  # typed already: composed
            if isinstance(node, DictConfig):
                node = OmegaConf.to_container(node, resolve=True)
            node = OmegaConf.merge(schema(cls), node)
        return _construct(cls, node, path)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None)
        raise UserError(f"bad config{f' at {path}{key}' if key else ''}: {error_line(exc)}") from None


def validate(cfg: Any) -> Config:
    """The checked :class:`Config` of a composed ``gcl train`` config (:func:`build`)."""
    return build(Config, cfg)


def load(path: str | os.PathLike) -> Config:
    """The checked :class:`Config` saved in a run's ``config.yaml``."""
    try:
        node = OmegaConf.load(path)
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: cannot read the run's config ({exc})") from None
    try:
        return validate(node)
    except UserError as exc:
        raise UserError(f"{path}: {exc}") from None


def to_yaml(settings: Any) -> str:
    """YAML of built settings (what a run saves as ``config.yaml``)."""
    return OmegaConf.to_yaml(OmegaConf.structured(settings))


def to_dict(settings: Any) -> dict[str, Any]:
    """Built settings as plain dicts and lists (what a checkpoint stores)."""
    return OmegaConf.to_container(OmegaConf.structured(settings))


def compose(overrides: list[str] | tuple[str, ...] = (), config_name: str = "config",
            config_dir: str | os.PathLike | None = None) -> DictConfig:
    """Compose ``<config_dir>/<config_name>.yaml`` (default: ``gcl train``'s root in the shipped
    configs, :func:`gcl.resources.config_path`) with ``overrides``
    through Hydra's compose API, for code and tests (the apps compose through ``@hydra.main``).
    Errors raise :class:`~gcl.errors.UserError`; the result is typed, not yet :func:`build`-checked."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException

    register()
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(Path(config_dir or config_path()).resolve()), version_base="1.3"):
            return hydra_compose(config_name=config_name, overrides=list(overrides))
    except (HydraException, OmegaConfBaseException) as exc:
        raise UserError(error_line(exc)) from None
    finally:
        GlobalHydra.instance().clear()


def run_app(app: Callable[[], Any], prog: str, argv: list[str]) -> int:
    """Run the ``@hydra.main`` app ``app`` with ``argv`` as its command line; its exit status.

    ``hydra.main`` takes its command line from ``sys.argv`` only, so ``sys.argv`` is ``[prog,
    *argv]`` for the call (how a subcommand hands Hydra its arguments). ``HYDRA_FULL_ERROR`` is
    set for the call so that Hydra raises its errors rather than printing them and exiting with
    status 1: a bad override (Hydra's or OmegaConf's error) and a bad value (:func:`validate`'s
    :class:`~gcl.errors.UserError` from the app) then reach :func:`gcl.errors.run_guarded`,
    which prints one line ``gcl: error: ...`` and returns 2. Everything else (``--cfg``,
    ``--info``, ``--help``, ``-m`` and the launchers) is Hydra's own.
    """
    from hydra.errors import HydraException

    register()
    saved_argv, saved_full_error = sys.argv, os.environ.get("HYDRA_FULL_ERROR")
    sys.argv = [prog, *argv]
    os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        app()
    except SystemExit as exc:  # --help, argparse's usage errors, a job's 128 + signal
        return exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    except (HydraException, OmegaConfBaseException) as exc:
        raise UserError(error_line(exc)) from None
    finally:
        sys.argv = saved_argv
        if saved_full_error is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = saved_full_error
    return 0
