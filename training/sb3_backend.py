"""Train the shared PPO policy with stable-baselines3 (parameter sharing): the default backend.

Every robot slot is one SB3 sub-env (padding masked); `train` reads top to bottom, writing the
run folder of `training.runs` and the checkpoints of ``checkpoints.py``. Time steps are SB3's:
one per agent slot per env step, padding included. Ctrl-C: `checkpoint_on_interrupt`.
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from supply_env.utils.files import atomic_path, load_json_bounded, remove_tree

from .config import ConfigError, TrainConfig, is_supply_scenario
from .curves import plot_learning_curves
from .evaluate import COST_INFO_KEYS
from .runs import (
    Schedule,
    append_eval_row,
    cut_logs,
    eval_every,
    eval_line,
    eval_plan_lines,
    model_metadata,
    planned_end,
    record_invocation,
    reference_levels,
    refuse_unsupported,
    report_interrupted,
    run_folder,
    sigint_deferred,
    sigint_ignored,
    start_run_folder,
)
from .runs import evaluation_rows as runs_evaluation_rows

MODEL_SUFFIX = ".zip"

HONOURED = frozenset(
    {
        *("scenario", "max_cycles", "reward", "cost_transform", "log_eps", "env_kwargs", "obs_features"),
        *("n_envs", "vec_env", "seed", "total_timesteps", "out_dir", "run_name", "checkpoint_freq"),
        *("eval_freq", "eval_episodes", "eval_seed", "resume", "overwrite", "progress_bar", "tensorboard"),
        *("torch_threads", "verbose", "hyperparams", "backend"),
        *("bc_teacher", "bc_rounds", "bc_episodes", "bc_epochs", "bc_learning_rate", "bc_log_std"),
        *("init_from", "init_log_std"),
        *("learning_rate", "learning_rate_schedule", "n_steps", "batch_size", "n_epochs", "gamma"),
        *("gae_lambda", "clip_range", "ent_coef", "vf_coef", "max_grad_norm", "target_kl", "net_arch"),
        *("activation", "log_std_init", "normalize_obs", "normalize_reward", "device", "policy_arch"),
        "set_centroid_gain",
        "residual_lloyd",
        "residual_gain_bins",
        "residual_gain_noise",
    }
)
"""TrainConfig fields this backend acts on; every other one is in `UNSUPPORTED`."""

UNSUPPORTED = {
    "num_env_runners": (TrainConfig.num_env_runners, "Ray env runners are the rllib backend's"),
    "num_envs_per_env_runner": (TrainConfig.num_envs_per_env_runner, "Ray env runners are the rllib backend's"),
    "ray_address": (TrainConfig.ray_address, "a Ray cluster is the rllib backend's"),
}
"""Fields this backend has no counterpart for: (the only value accepted, why)."""


def check_config(cfg: TrainConfig) -> None:
    """Refuse (`runs.refuse_unsupported`) any `UNSUPPORTED` field set to something this backend would not do."""
    refuse_unsupported(cfg, "sb3", UNSUPPORTED, "rllib")


def stem_of(path: str | Path) -> Path:
    """``runs/x/model.zip`` -> ``runs/x/model`` (the common stem of a model's files)."""
    path = Path(path)
    return path.with_suffix("") if path.suffix == MODEL_SUFFIX else path


def run_is_complete(run_dir: Path, total_timesteps: int) -> bool:
    """The run's final model exists, is intact, and reached ``total_timesteps``."""
    from .checkpoints import files_intact

    meta = run_dir / "model.json"
    if not meta.is_file() or not files_intact(run_dir / "model"):
        return False
    return load_json_bounded(meta, what="model metadata").get("num_timesteps", -1) >= total_timesteps


def prepare_run_folder(cfg: TrainConfig) -> tuple[Path, Path | None, bool]:
    """The run folder, created or checked, the checkpoint stem to resume from (None: a new
    run), and whether the run is already complete. Never reuses an existing folder silently."""
    from .checkpoints import is_complete, latest_complete, remove_later

    run_dir = run_folder(cfg, "ppo")
    if cfg.resume is None or not (run_dir / "config.yaml").is_file():
        start_run_folder(cfg, run_dir)
        return run_dir, None, False
    if Path(cfg.resume).suffix != MODEL_SUFFIX and run_is_complete(run_dir, cfg.total_timesteps):
        return run_dir, None, True  # "auto" or a folder: nothing left to do
    if Path(cfg.resume).suffix == MODEL_SUFFIX:
        stem = stem_of(cfg.resume)
        if not is_complete(stem):
            raise ConfigError(f"TrainConfig.resume: checkpoint {cfg.resume!r} is incomplete or not resumable")
    else:
        stem = latest_complete(run_dir)
    if stem is None:
        legacy = [p.name for p in (run_dir / "checkpoints").glob("*.json") if not ckpt_json_is_ours(p)]
        if legacy or (run_dir / "model.json").is_file():  # results that a restart would delete
            raise ConfigError(
                f"TrainConfig.resume: {str(run_dir)!r} holds results but no resumable checkpoint (written by "
                "an earlier version, or checkpoint_freq 0); start it again with --overwrite instead of "
                "--resume, or choose another --run-name"
            )
        print(f"note: {run_dir} has no complete checkpoint; starting it from the beginning", file=sys.stderr)
        cut_logs(run_dir, None)
        remove_tree(run_dir / "checkpoints")
        return run_dir, None, False
    for later in remove_later(run_dir, stem):
        print(f"note: removed {later.name}, written after the checkpoint resumed from", file=sys.stderr)
    return run_dir, stem, False


def sb3_metadata(cfg: TrainConfig, num_timesteps: int) -> dict[str, Any]:
    """`runs.model_metadata`; env copy c is seeded ``seed + c``."""
    return model_metadata(cfg, num_timesteps, [cfg.seed + c for c in range(cfg.n_envs)])


def ckpt_json_is_ours(path: Path) -> bool:
    """A checkpoint metadata file written by this version (it lists its files' digests)."""
    try:
        return "files_sha256" in load_json_bounded(path, what="checkpoint metadata")
    except (OSError, json.JSONDecodeError):
        return True  # cut by a kill while written: one of ours, incomplete


def make_callbacks(
    cfg: TrainConfig,
    run_dir: Path,
    state: dict[str, Any] | None,
    references: dict[str, tuple[float, float]] | None = None,
) -> list[Any]:
    """Checkpointing, periodic evaluation (printed against ``references``, `runs.eval_line`), the
    extra logs (final team cost, masked explained variance) and the progress bar; their
    schedules continue from a checkpoint's ``state``. The first callback is the checkpoint
    callback whose ``snapshot`` an interrupt writes (`save_interrupted`)."""
    saved = {} if state is None else state["callbacks"]
    evaluation = periodic_eval_callback(cfg, run_dir, saved, references or {})
    callbacks = [checkpoint_callback(cfg, run_dir, saved, evaluation.schedule), extra_logs_callback(), evaluation]
    return callbacks + [timestep_bar(cfg)] if cfg.progress_bar else callbacks


def checkpoint_callback(cfg: TrainConfig, run_dir: Path, saved: dict[str, Any], eval_schedule: Schedule) -> Any:
    """Every ``checkpoint_freq`` timesteps, between two PPO iterations (after the update, before
    the next rollout, where nothing is half done): a resumable checkpoint. At every iteration
    boundary the checkpoint's files are also kept in memory (``snapshot``: timesteps, files)
    for an interrupt to write."""
    from stable_baselines3.common.callbacks import BaseCallback

    from .checkpoints import capture_state, checkpoint_files, write_checkpoint

    class CheckpointCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.schedule = Schedule(cfg.checkpoint_freq, saved.get("checkpoint_next_at", cfg.checkpoint_freq))
            self.snapshot: tuple[int, Any] | None = None  # (timesteps, checkpoints.CheckpointFiles)

        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            self.boundary(keep=True)

        def _on_training_end(self) -> None:
            self.boundary(keep=False)

        def boundary(self, keep: bool) -> None:
            due = self.schedule.due(self.model.num_timesteps)
            if not (due or keep):
                return
            with sigint_deferred():  # a Ctrl-C here would leave torch's zip writer half done
                timesteps = self.model.num_timesteps
                schedules = {"checkpoint_next_at": self.schedule.next_at, "eval_next_at": eval_schedule.next_at}
                files = checkpoint_files(self.model, capture_state(self.model, run_dir, schedules))
                if keep:
                    self.snapshot = (timesteps, files)
                if due:
                    write_checkpoint(run_dir / "checkpoints" / f"ppo_{timesteps}", files, sb3_metadata(cfg, timesteps))

    return CheckpointCallback()


def extra_logs_callback() -> Any:
    """rollout/final_J: median team cost J at the end of the episodes that ended in the rollout
    (raw, from ``info``); train/explained_variance_active: explained variance of the value
    function over active (non-padding) transitions only; rollout/active_fraction."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.utils import explained_variance

    from .vec_env import MaskedRolloutBuffer

    class ExtraLogsCallback(BaseCallback):
        def _on_rollout_start(self) -> None:
            self.final_costs: dict[tuple[int, int], float] = {}

        def _on_step(self) -> bool:
            infos, dones = self.locals["infos"], self.locals["dones"]
            per_copy = getattr(self.training_env.unwrapped, "agents_per_env", 1)
            for slot in np.flatnonzero(dones):
                info = infos[slot]
                key = next((k for k in COST_INFO_KEYS if k in info), None)
                if "episode" in info and key is not None:
                    # one value per env copy and episode (every robot reports the same J)
                    self.final_costs[(int(slot // per_copy), self.model.num_timesteps)] = float(info[key])
            return True

        def _on_rollout_end(self) -> None:
            if self.final_costs:
                self.logger.record("rollout/final_J", float(np.median(list(self.final_costs.values()))))
            buffer = getattr(self.model, "rollout_buffer", None)  # on-policy algorithms (PPO) only
            if isinstance(buffer, MaskedRolloutBuffer):
                mask = buffer.active
                variance = explained_variance(buffer.values[mask], buffer.returns[mask])
                self.logger.record("train/explained_variance_active", float(variance))
                self.logger.record("rollout/active_fraction", float(mask.mean()))

    return ExtraLogsCallback()


def periodic_eval_callback(
    cfg: TrainConfig, run_dir: Path, saved: dict[str, Any], references: dict[str, tuple[float, float]]
) -> Any:
    """At the first iteration boundary after every `runs.eval_every` timesteps (the first at 0,
    before any update) and at the end of training: the deterministic policy (with the current,
    frozen observation statistics) on ``eval_episodes`` held-out seeded episodes. Logs
    eval/final_J (median team cost J after the last step) and eval/mean_J (median over episodes
    of the episode-averaged J), appends them to <run>/eval.csv and prints them next to
    ``references``."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    class PeriodicEvalCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            every = eval_every(cfg.eval_freq, cfg.total_timesteps)
            self.schedule = Schedule(every, saved.get("eval_next_at", 0))  # 0: before the first update
            self.env_cache: dict[str, Any] = {}  # the ParallelEnv of episode-by-episode evaluations

        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            if self.schedule.due(self.model.num_timesteps):
                self.evaluate()

        def _on_training_end(self) -> None:
            if self.schedule.every:
                self.evaluate()  # the final model (no rollout starts at the end)

        def evaluate(self) -> None:
            timesteps = self.model.num_timesteps
            rows = evaluation_rows(self.model, cfg, self.env_cache)
            scalars = append_eval_row(run_dir, cfg, timesteps, rows)
            for key, value in scalars.items():
                self.logger.record(key, value)
            tqdm.write(eval_line(timesteps, scalars, references), file=sys.stderr)

    return PeriodicEvalCallback()


def timestep_bar(cfg: TrainConfig) -> Any:
    """A tqdm bar over the timesteps this run will really reach: PPO collects whole rollouts, so
    the end is total_timesteps rounded up to a whole rollout."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    class TimestepBar(BaseCallback):
        def _on_training_start(self) -> None:
            env = self.model.get_env()
            assert env is not None  # PPO is built with its VecEnv
            self.num_envs = env.num_envs
            # SB3 types BaseCallback.model as BaseAlgorithm; here it is PPO, which has n_steps
            rollout = self.model.n_steps * self.num_envs  # pyright: ignore[reportAttributeAccessIssue]
            start = self.model.num_timesteps
            end = planned_end(cfg.total_timesteps, rollout, start)
            self.bar = tqdm(total=end, initial=start, desc="timesteps", unit="step")

        def _on_step(self) -> bool:
            self.bar.update(self.num_envs)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    return TimestepBar()


MINI_BATCH_WARNING = r"You have specified a mini-batch size"
"""SB3's warning (on building or loading PPO) that ``n_steps * n_envs`` is no multiple of
``batch_size``. It counts SB3's sub-envs, the robot slots of every env copy, and the masked
buffer cuts its mini-batches from the active transitions only: `plan_lines` says instead what
a rollout is and how it is cut."""


@contextmanager
def no_mini_batch_warning() -> Iterator[None]:
    """Silence `MINI_BATCH_WARNING` (and nothing else) inside the block."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=MINI_BATCH_WARNING, category=UserWarning)
        yield


def plan_lines(cfg: TrainConfig, num_envs: int, n_steps: int, batch_size: int, start: int) -> list[str]:
    """What the run will do, in its own terms: the sub-envs behind a rollout and its
    mini-batches, and when it evaluates against what."""
    slots = num_envs // cfg.n_envs
    rollout = n_steps * num_envs
    batches, last = -(-rollout // batch_size), rollout % batch_size
    if batches == 1:
        cut = f"one mini-batch of {rollout} per epoch"
    elif last:
        cut = f"{batches} mini-batches per epoch ({batches - 1} of {batch_size}, one of {last})"
    else:
        cut = f"{batches} mini-batches of {batch_size} per epoch"
    lines = [
        f"training: {cfg.n_envs} env copies x {slots} robot slots = {num_envs} sub-envs; a rollout is {n_steps} "
        f"steps x {num_envs} = {rollout} timesteps, cut into {cut} (fewer where padding slots are left out)"
    ]
    return lines + eval_plan_lines(cfg, start)


@contextmanager
def checkpoint_on_interrupt(
    cfg: TrainConfig, run_dir: Path, model: Any, venv: Any, callbacks: list[Any]
) -> Iterator[None]:
    """On a KeyboardInterrupt inside the block: `save_interrupted` (``callbacks``: those of the
    learning, once made), close the logs and the env, and raise it again."""
    try:
        yield
    except KeyboardInterrupt:
        save_interrupted(cfg, run_dir, callbacks, model.num_timesteps)
        model.logger.close()
        venv.close()
        raise


def save_interrupted(cfg: TrainConfig, run_dir: Path, callbacks: list[Any], timesteps: int) -> None:
    """After a KeyboardInterrupt at ``timesteps``: write the checkpoint of the last iteration
    boundary (the first callback's ``snapshot``) unless it is on disk already, and say how to
    continue."""
    from .checkpoints import is_complete, latest_complete, write_checkpoint

    for callback in callbacks:
        if hasattr(callback, "bar"):
            callback.bar.close()
    snapshot = callbacks[0].snapshot if callbacks else None
    with sigint_ignored():
        if snapshot is not None:
            at, files = snapshot
            stem = run_dir / "checkpoints" / f"ppo_{at}"
            if not is_complete(stem):
                write_checkpoint(stem, files, sb3_metadata(cfg, at))
        stem = latest_complete(run_dir)
    saved = (
        None if stem is None else (json.loads(Path(str(stem) + ".json").read_text())["num_timesteps"], f"{stem}.zip")
    )
    report_interrupted(run_dir, timesteps, saved, "iteration", "the last iteration boundary")


def start_from_model(model: Any, venv: Any, path: Path, log_std: float | None) -> None:
    """Load ``path``'s policy (actor and critic) into ``model`` and its VecNormalize statistics
    into ``venv``; then set the log std to ``log_std`` (None: keep)."""
    import pickle

    import torch
    from stable_baselines3 import PPO

    if not path.is_file():
        raise ConfigError(f"TrainConfig.init_from: model file {str(path)!r} does not exist")
    source = PPO.load(str(path), device="cpu")
    if source.observation_space.shape != model.observation_space.shape:
        raise ConfigError(
            f"TrainConfig.init_from: {str(path)!r} has observations of shape {source.observation_space.shape}, "
            f"this run {model.observation_space.shape} (obs_features or scenario differ)"
        )
    model.policy.load_state_dict(source.policy.state_dict())
    stats = stem_of(path).with_name(stem_of(path).name + ".vecnormalize.pkl")
    if stats.is_file() and hasattr(venv, "obs_rms"):
        saved = pickle.loads(stats.read_bytes())
        venv.obs_rms, venv.ret_rms = saved.obs_rms, saved.ret_rms
    if log_std is not None:
        with torch.no_grad():
            model.policy.log_std.fill_(log_std)


def evaluation_rows(model: Any, cfg: TrainConfig, env_cache: dict[str, Any]) -> list[dict[str, Any]]:
    """`runs.evaluation_rows` of the deterministic ``model`` with its current, frozen observation
    statistics (an SB3 `evaluate.PolicyEntry` of the run's observation features)."""
    from .evaluate import ModelPolicy, PolicyEntry

    policy = ModelPolicy.of_model(model, model.get_vec_normalize_env())
    return runs_evaluation_rows(PolicyEntry("sb3", model=policy, obs_features=cfg.obs_features), cfg, env_cache)


def vec_env_kind(cfg: TrainConfig) -> str:
    """The SB3 adapter of ``cfg``, decided by the env kind alone: "batched" for a supply_env
    scenario (`training.vec_env.SupplyVecEnv`, every configuration), "loop" for another
    PettingZoo env (`training.pettingzoo_vec_env.ParallelEnvVecEnv`). A ``cfg.vec_env`` naming
    the other adapter is a ConfigError ("auto" names the one that runs)."""
    kind = "batched" if is_supply_scenario(cfg.scenario) else "loop"
    if cfg.vec_env not in ("auto", kind):
        raise ConfigError(
            f"TrainConfig.vec_env={cfg.vec_env!r}: scenario {cfg.scenario!r} trains on the {kind!r} adapter "
            f"(a supply_env scenario on the vector env, another PettingZoo env on the loop); use 'auto'"
        )
    return kind


def make_vec_env(cfg: TrainConfig) -> Any:
    """The SB3 VecEnv of `vec_env_kind`."""
    from supply_env.maths.threads import use_torch_friendly_threading

    from .envs import env_arguments, env_factories
    from .pettingzoo_vec_env import ParallelEnvVecEnv
    from .vec_env import make_supply_vec_env

    if vec_env_kind(cfg) == "batched":
        use_torch_friendly_threading()  # numba's default OpenMP layer slows torch
        return make_supply_vec_env(cfg.n_envs, **env_arguments(cfg))
    return ParallelEnvVecEnv(env_factories(cfg.n_envs, **env_arguments(cfg)))


def train(cfg: TrainConfig, command: str = "") -> Path:
    """Run one training (or continue an interrupted one) and return the run folder."""
    import torch
    from stable_baselines3.common.utils import set_random_seed

    from . import checkpoints as ckpt

    check_config(cfg)  # a field this backend would ignore fails before anything is touched

    # seeding first (Python, NumPy, torch), and a fixed thread count for reproducibility;
    #    a resumed run restores the checkpoint's random states just before learning
    set_random_seed(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)

    vec_env_kind(cfg)  # a --vec-env that cannot run fails before the run folder is touched

    # run folder (new, replaced with --overwrite, or resumed): resolved config + command line
    run_dir, resume, complete = prepare_run_folder(cfg)
    record_invocation(cfg, run_dir, command)
    if complete:
        print(f"note: {run_dir} is complete ({cfg.total_timesteps} timesteps); nothing to resume", file=sys.stderr)
        with atomic_path(run_dir / "learning_curves.png") as tmp:
            plot_learning_curves(run_dir, tmp, title=run_dir.name)
        return run_dir
    for name in ("model.json", "model.zip", "model.vecnormalize.pkl", "model.vecnormalize.npz", "learning_curves.png"):
        (run_dir / name).unlink(missing_ok=True)  # a final model from before the checkpoint's future
    state = None
    if resume is not None:
        state = ckpt.load_state(resume)
        print(f"note: resuming {run_dir} from {resume.name} ({state['num_timesteps']} timesteps)", file=sys.stderr)
    cut_logs(run_dir, None if state is None else state["log_rows"])

    venv = training_vec_env(cfg, resume, state)
    model = build_model(cfg, venv, resume, state)
    model.set_logger(ckpt.make_logger(run_dir, cfg.tensorboard, cfg.verbose, state))

    # from here on, Ctrl-C writes the checkpoint of the last iteration boundary and says how to go on
    callbacks: list[Any] = []
    with checkpoint_on_interrupt(cfg, run_dir, model, venv, callbacks):
        if resume is None:
            warm_start(cfg, model, venv, run_dir)
        wall = learn(cfg, model, venv, run_dir, state, callbacks)

    # final model + statistics + metadata (written last, atomically), learning curves
    meta = sb3_metadata(cfg, model.num_timesteps) | {
        "wall_time_s": round(wall, 1),
        "resumed_from": None if resume is None else resume.name,
    }
    ckpt.save_checkpoint(model, run_dir / "model", meta, None)
    model.logger.close()
    with atomic_path(run_dir / "learning_curves.png") as tmp:
        plot_learning_curves(run_dir, tmp, title=run_dir.name)
    venv.close()
    return run_dir


def training_vec_env(cfg: TrainConfig, resume: Path | None, state: dict[str, Any] | None) -> Any:
    """The vectorised env (every robot slot of every copy one SB3 sub-env) under its
    normalisation; a resumed run continues the checkpoint's env copies mid-episode and its
    statistics."""
    import pickle

    from . import checkpoints as ckpt
    from .vec_env import MaskedVecNormalize

    venv: Any = make_vec_env(cfg)
    if state is not None:
        venv = ckpt.restore_env(state, venv)
    vecnorm_file = None if resume is None else Path(str(resume) + ckpt.VECNORM_SUFFIX)
    if vecnorm_file is not None and vecnorm_file.is_file():
        vecnorm = pickle.loads(vecnorm_file.read_bytes())  # SB3's VecNormalize.load, from the checked bytes
        vecnorm.set_venv(venv)
        vecnorm.training = True
        return vecnorm
    if cfg.normalize_obs or cfg.normalize_reward:
        return MaskedVecNormalize(venv, norm_obs=cfg.normalize_obs, norm_reward=cfg.normalize_reward, gamma=cfg.gamma)
    return venv


def build_model(cfg: TrainConfig, venv: Any, resume: Path | None, state: dict[str, Any] | None) -> Any:
    """The PPO model: new, or the checkpoint's (its saved hyperparameters, last observation
    and episode starts; force_reset=False keeps them so no episode is restarted), its rollout
    buffer reading the env's padding mask."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import LinearSchedule

    from .set_policy import ACTIVATIONS
    from .vec_env import MaskedRolloutBuffer, attach_active_mask

    if resume is not None:
        exact = state is not None and state["env"] is not None
        with no_mini_batch_warning():
            model = PPO.load(str(resume) + MODEL_SUFFIX, env=venv, device=cfg.device, force_reset=not exact)
        attach_active_mask(model)
        return model
    learning_rate: Any = cfg.learning_rate
    if cfg.learning_rate_schedule == "linear":
        learning_rate = LinearSchedule(cfg.learning_rate, 0.0, 1.0)
    policy_kwargs: dict[str, Any] = {
        "net_arch": {"pi": list(cfg.net_arch), "vf": list(cfg.net_arch)},
        "activation_fn": ACTIVATIONS[cfg.activation],
        "log_std_init": cfg.log_std_init,
    }
    policy: Any = "MlpPolicy"
    if cfg.policy_arch == "set":
        policy_kwargs |= set_policy_kwargs(cfg, venv)
    if cfg.residual_lloyd:
        from .residual_policy import ResidualActorCriticPolicy

        policy = ResidualActorCriticPolicy
        if cfg.residual_gain_bins:
            policy_kwargs["gain_bins"] = cfg.residual_gain_bins
        if cfg.residual_gain_noise:
            policy_kwargs["gain_noise"] = float(cfg.residual_gain_noise)
    with no_mini_batch_warning():
        model = PPO(
            policy,
            venv,
            learning_rate=learning_rate,
            n_steps=cfg.n_steps,
            batch_size=cfg.batch_size,
            n_epochs=cfg.n_epochs,
            gamma=cfg.gamma,
            gae_lambda=cfg.gae_lambda,
            clip_range=cfg.clip_range,
            ent_coef=cfg.ent_coef,
            vf_coef=cfg.vf_coef,
            max_grad_norm=cfg.max_grad_norm,
            target_kl=cfg.target_kl,
            rollout_buffer_class=MaskedRolloutBuffer,
            policy_kwargs=policy_kwargs,
            seed=cfg.seed,
            device=cfg.device,
            verbose=cfg.verbose,
        )
    attach_active_mask(model)
    return model


def set_policy_kwargs(cfg: TrainConfig, venv: Any) -> dict[str, Any]:
    """The ``policy_kwargs`` entries of ``policy_arch="set"``: `training.set_policy.SetFeaturesExtractor`
    on the observation layout of ``venv`` (a `training.vec_env.SupplyVecEnv`, maybe wrapped)."""
    import dataclasses

    from .set_policy import SetFeaturesExtractor, set_extractor_kwargs
    from .vec_env import SupplyVecEnv

    inner = venv.unwrapped if hasattr(venv, "unwrapped") else venv
    if not isinstance(inner, SupplyVecEnv) or inner.shaping is not None and inner.shaping.centroid:
        raise ConfigError(
            f"TrainConfig.policy_arch='set' needs a supply_env scenario without obs_features, got {cfg.scenario!r}"
        )
    layout = dataclasses.replace(inner.venv.observation_layout, presence=inner.roster == "fixed")
    return {
        "features_extractor_class": SetFeaturesExtractor,
        "features_extractor_kwargs": set_extractor_kwargs(layout, cfg.activation, centroid_gain=cfg.set_centroid_gain),
    }


def warm_start(cfg: TrainConfig, model: Any, venv: Any, run_dir: Path) -> None:
    """A new run's optional second phase (weights and normalisation statistics of an earlier
    model), and its optional warm start of the actor by imitation of a scripted teacher
    (DAgger), checkpointed (resumable) before PPO starts."""
    import torch

    from . import checkpoints as ckpt

    if cfg.init_from is not None:
        start_from_model(model, venv, Path(cfg.init_from), cfg.init_log_std)
    if cfg.bc_teacher is not None:
        from .imitation import dagger_warm_start

        dagger_warm_start(cfg, model, run_dir)
        if cfg.bc_log_std is not None:
            with torch.no_grad():
                model.policy.log_std.fill_(cfg.bc_log_std)
        stem = run_dir / "checkpoints" / "ppo_0_bc"
        ckpt.save_checkpoint(model, stem, sb3_metadata(cfg, 0), ckpt.capture_state(model, run_dir, {}))


def learn(
    cfg: TrainConfig, model: Any, venv: Any, run_dir: Path, state: dict[str, Any] | None, callbacks: list[Any]
) -> float:
    """Learn (whole rollouts: the run ends at total_timesteps rounded up to one), the scripted
    policies' levels first, to read the evaluations against; ``callbacks`` (empty) receives the
    learning's callbacks for an interrupt. Returns the wall time in seconds."""
    from . import checkpoints as ckpt

    rollout = model.n_steps * venv.num_envs
    end = planned_end(cfg.total_timesteps, rollout, model.num_timesteps)
    for line in plan_lines(cfg, venv.num_envs, model.n_steps, model.batch_size, model.num_timesteps):
        print(line, file=sys.stderr)
    if end != cfg.total_timesteps and model.num_timesteps < cfg.total_timesteps:
        print(
            f"note: PPO collects whole rollouts of {rollout} timesteps (n_steps x sub-envs): "
            f"this run ends at {end}, not total_timesteps={cfg.total_timesteps}",
            file=sys.stderr,
        )
    references = reference_levels(cfg, run_dir)
    callbacks.extend(make_callbacks(cfg, run_dir, state, references))
    if state is not None:
        ckpt.restore_random_state(model, state)
    start = time.time()
    model.learn(
        total_timesteps=max(cfg.total_timesteps - model.num_timesteps, 0),
        callback=callbacks,
        progress_bar=False,  # TimestepBar counts the timesteps the run really reaches
        reset_num_timesteps=state is None,
    )
    wall = time.time() - start
    model.logger.dump(step=model.num_timesteps)  # SB3 logs an update's losses only at the next dump
    return wall
