"""Train one PPO policy shared by every robot (parameter sharing) with stable-baselines3.

Read top to bottom: parse the typed config (defaults < hyperparams YAML < flags), seed,
create the run folder (resolved config + command line), build the vectorised env (every
robot slot one SB3 sub-env, padding masked), build or resume the model, learn with a
progress bar, TensorBoard/CSV logging and periodic checkpoints, save the final model with
its VecNormalize statistics and metadata, and plot the learning curves.

    supply-env train --scenario paper1 --total-timesteps 2000000
    python -m supply_env.training.train --scenario mpe2_simple_spread --total-timesteps 20000

Run folder ``<out_dir>/<run_name>/``::

    config.yaml            resolved TrainConfig (every field)
    command.txt            every command line the run was started or resumed with
    progress.csv, tb/      SB3 logger output (CSV and TensorBoard), appended to on resume
    eval.csv               periodic held-out evaluation, appended to on resume
    checkpoints/ppo_<t>.{zip,vecnormalize.pkl,state.pkl,json}   resumable (checkpoints.py)
    model.zip, model.vecnormalize.pkl, model.json   final model, normalisation statistics, metadata
    learning_curves.png

``model.json`` holds what evaluation needs to rebuild the env the model was trained on
(scenario, max_cycles, reward, env_kwargs). Time steps are SB3's: one per agent slot per env
step, padding slots of smaller teams included.

A run folder is never silently reused: an existing ``--run-name`` is an error unless
``--resume`` (continue it exactly, see ``training/checkpoints.py``) or ``--overwrite``
(delete it and start again).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from supply_env.files import atomic_path, atomic_write_text, load_json_bounded, load_yaml_bounded, remove_tree

from .config import (
    ConfigError,
    TrainConfig,
    from_mapping,
    load_hyperparams,
    parse,
    reward_argument,
    to_dict,
    validate_train,
)
from .curves import plot_learning_curves
from .imitation import learner_policy

MODEL_SUFFIX = ".zip"
COST_INFO_KEYS = ("team_cost", "total_cost", "J")
"""Per-agent ``info`` keys searched (in order) for the team cost J logged as rollout/final_J."""

RESUME_MAY_CHANGE = (
    *("total_timesteps", "progress_bar", "verbose", "resume", "overwrite", "out_dir", "run_name"),
    *("ray_address", "num_env_runners", "num_envs_per_env_runner"),  # rllib: where and how widely it samples
)
"""Fields a resumed run may take from the command line; every other one comes from its config.yaml."""


def _help_defaults(argv: list[str]) -> tuple[dict[str, Any] | None, str | None]:
    """For ``--help``: the values that apply to the chosen scenario (ppo.yml over the
    dataclass defaults), and an epilog that says where they come from."""
    if not any(a in ("-h", "--help") for a in argv):
        return None, None
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--scenario", default=TrainConfig.scenario)
    pre.add_argument("--hyperparams", default=None)
    known, _ = pre.parse_known_args(argv)
    source = known.hyperparams or "training/hyperparams/ppo.yml"
    epilog = (
        f"Defaults shown are those of --scenario {known.scenario}: the dataclass defaults overridden by "
        f"{source} [{known.scenario}]. Run 'supply-env train --scenario NAME --help' for another scenario."
    )
    return load_hyperparams(known.scenario, known.hyperparams), epilog


def run_folder_of(resume: str, out_dir: str, run_name: str | None) -> Path:
    """The run folder a ``--resume`` value names ("auto": <out_dir>/<run_name>)."""
    if resume == "auto":
        if run_name is None:
            raise ConfigError("TrainConfig.resume='auto' needs --run-name (the run folder to continue)")
        return Path(out_dir) / run_name
    path = Path(resume)
    return path if path.is_dir() else path.parent.parent  # <run>/checkpoints/ppo_<t>.zip


def resumed_layer(cli: dict[str, Any]) -> dict[str, Any] | None:
    """The saved config of the run ``cli['resume']`` continues (None: "auto" with no run yet).
    Flags other than `RESUME_MAY_CHANGE` must agree with it."""
    out_dir = cli.get("out_dir", TrainConfig.out_dir)
    run_dir = run_folder_of(cli["resume"], out_dir, cli.get("run_name"))
    config = run_dir / "config.yaml"
    if not config.is_file():
        if cli["resume"] == "auto" and not (run_dir.is_dir() and any(run_dir.iterdir())):
            return None  # nothing to continue: a new run
        raise ConfigError(f"TrainConfig.resume: {str(run_dir)!r} is not a run folder (no config.yaml)")
    if cli["resume"] != "auto":  # the folder is named by the path; flags may only repeat it
        if "out_dir" in cli and Path(cli["out_dir"]).resolve() != run_dir.parent.resolve():
            raise ConfigError(
                f"TrainConfig.out_dir: {cli['out_dir']!r} is not the resumed run's {str(run_dir.parent)!r}"
            )
        if "run_name" in cli and cli["run_name"] != run_dir.name:
            raise ConfigError(f"TrainConfig.run_name: {cli['run_name']!r} is not the resumed run's {run_dir.name!r}")
    saved = from_mapping(TrainConfig, load_yaml_bounded(config, what="run config") or {}, str(config))
    for key, value in cli.items():
        if key not in RESUME_MAY_CHANGE and saved.get(key) != value:
            raise ConfigError(
                f"TrainConfig.{key}: a resumed run keeps its configuration ({saved.get(key)!r} in {config}), "
                f"got {value!r}"
            )
    return saved | {"out_dir": str(run_dir.parent), "run_name": run_dir.name}


def parse_args(argv: list[str] | None = None) -> TrainConfig:
    """TrainConfig from the command line, with the scenario's YAML hyperparameters underneath
    (or, with ``--resume``, the resumed run's saved configuration)."""
    argv = sys.argv[1:] if argv is None else list(argv)

    def layer(cli: dict[str, Any]) -> dict[str, Any]:
        if cli.get("resume") is not None:
            saved = resumed_layer(cli)
            if saved is not None:
                return saved
        scenario = cli.get("scenario", TrainConfig.scenario)
        return load_hyperparams(scenario, cli.get("hyperparams"))

    shown, epilog = _help_defaults(argv)
    cfg = parse(
        TrainConfig,
        argv,
        prog="supply-env train",
        description=(__doc__ or "").split("\n\n")[0],
        layers=layer,
        shown=shown,
        epilog=epilog,
    )
    return validate_train(cfg)


# --------------------------------------------------------------------------------------------
# run folder
# --------------------------------------------------------------------------------------------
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


def start_run_folder(cfg: TrainConfig, run_dir: Path) -> None:
    """Create ``run_dir`` for a new run (SB3 and RLlib backends alike). An existing non-empty
    folder is refused, or emptied with ``--overwrite``; with ``--resume`` it holds no run yet."""
    if cfg.resume is None and run_dir.is_dir() and any(run_dir.iterdir()):
        if not cfg.overwrite:
            raise ConfigError(
                f"TrainConfig.run_name: run folder {str(run_dir)!r} already exists; add --resume auto to "
                "continue it, --overwrite to replace it, or choose another --run-name"
            )
        remove_tree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)


def prepare_run_folder(cfg: TrainConfig) -> tuple[Path, Path | None, bool]:
    """The run folder, created or checked, the checkpoint stem to resume from (None: a new
    run), and whether the run is already complete. Never reuses an existing folder silently."""
    from .checkpoints import cut_logs, is_complete, latest_complete, remove_later

    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    run_dir = Path(cfg.out_dir) / (
        cfg.run_name or f"{Path(cfg.scenario).stem}__ppo__{cfg.seed}__{stamp}"
    )  # a file: its stem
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


def ckpt_json_is_ours(path: Path) -> bool:
    """A checkpoint metadata file written by this version (it lists its files' digests)."""
    try:
        return "files_sha256" in load_json_bounded(path, what="checkpoint metadata")
    except (OSError, ValueError):  # (json.JSONDecodeError is a ValueError)
        return True  # cut by a kill while written: one of ours, incomplete


def record_invocation(cfg: TrainConfig, run_dir: Path, command: str) -> None:
    """config.yaml (the resolved config, rewritten) and command.txt (one entry per start or resume)."""
    saved = to_dict(cfg) | {"resume": None, "overwrite": False}
    atomic_write_text(run_dir / "config.yaml", yaml.safe_dump(saved, sort_keys=False))
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    previous = (run_dir / "command.txt").read_text() if (run_dir / "command.txt").is_file() else ""
    entry = f"{command or shlex.join(sys.argv)}\n# {stamp} process: {shlex.join(sys.argv)}\n"
    atomic_write_text(run_dir / "command.txt", previous + entry)


def model_metadata(cfg: TrainConfig, num_timesteps: int) -> dict[str, Any]:
    """What evaluation needs to rebuild the training env, and where the model came from."""
    return {
        "algo": "ppo",
        "scenario": cfg.scenario,
        "max_cycles": cfg.max_cycles,
        "reward": cfg.reward,
        "cost_transform": cfg.cost_transform,
        "log_eps": cfg.log_eps,
        "env_kwargs": cfg.env_kwargs,
        "obs_features": cfg.obs_features,
        "roster": cfg.env_kwargs.get("roster", "fixed"),
        "seed": cfg.seed,
        "num_timesteps": int(num_timesteps),
        "training_seeds": [cfg.seed + c for c in range(cfg.n_envs)],
    }


# --------------------------------------------------------------------------------------------
# callbacks
# --------------------------------------------------------------------------------------------
def make_callbacks(cfg: TrainConfig, run_dir: Path, state: dict[str, Any] | None) -> list[Any]:
    """Checkpointing, periodic evaluation, the extra logs (final team cost, masked explained
    variance) and the progress bar; their schedules continue from a checkpoint's ``state``."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.utils import explained_variance

    from .checkpoints import capture_state, save_checkpoint
    from .vec_env import MaskedRolloutBuffer

    saved = {} if state is None else state["callbacks"]

    class CheckpointCallback(BaseCallback):
        """Every ``checkpoint_freq`` timesteps, between two PPO iterations (after the update,
        before the next rollout, where nothing is half done): a resumable checkpoint."""

        def __init__(self) -> None:
            super().__init__()
            self.next_at = saved.get("checkpoint_next_at", cfg.checkpoint_freq)

        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            self.maybe_save()

        def _on_training_end(self) -> None:
            self.maybe_save()

        def maybe_save(self) -> None:
            if not cfg.checkpoint_freq or self.num_timesteps < self.next_at:
                return
            while self.next_at <= self.num_timesteps:
                self.next_at += cfg.checkpoint_freq
            stem = run_dir / "checkpoints" / f"ppo_{self.num_timesteps}"
            schedules = {"checkpoint_next_at": self.next_at, "eval_next_at": evaluation.next_at}
            state = capture_state(self.model, run_dir, schedules)
            save_checkpoint(self.model, stem, model_metadata(cfg, self.num_timesteps), state)

    class ExtraLogsCallback(BaseCallback):
        """rollout/final_J: median team cost J at the end of the episodes that ended in the
        rollout (raw, from ``info``); train/explained_variance_active: explained variance of
        the value function over active (non-padding) transitions only."""

        def _on_rollout_start(self) -> None:
            self.final_costs: dict[tuple[int, int], float] = {}

        def _on_step(self) -> bool:
            infos, dones = self.locals["infos"], self.locals["dones"]
            env = self.training_env.unwrapped
            per_copy = getattr(env, "agents_per_env", 1)
            for slot in np.flatnonzero(dones):
                info = infos[slot]
                if "episode" not in info:
                    continue
                for key in COST_INFO_KEYS:
                    if key in info:
                        # one value per env copy and episode (every robot reports the same J)
                        self.final_costs[(int(slot // per_copy), self.model.num_timesteps)] = float(info[key])
                        break
            return True

        def _on_rollout_end(self) -> None:
            if self.final_costs:
                values = np.array(list(self.final_costs.values()))
                self.logger.record("rollout/final_J", float(np.median(values)))
            buffer = getattr(self.model, "rollout_buffer", None)  # on-policy algorithms (PPO) only
            if isinstance(buffer, MaskedRolloutBuffer):
                mask = buffer.active
                self.logger.record(
                    "train/explained_variance_active",
                    float(explained_variance(buffer.values[mask], buffer.returns[mask])),
                )
                self.logger.record("rollout/active_fraction", float(mask.mean()))

    class PeriodicEvalCallback(BaseCallback):
        """Every ``eval_freq`` timesteps: the deterministic policy (with the current, frozen
        observation statistics) on ``eval_episodes`` held-out seeded episodes. Logs
        eval/final_J (median team cost J after the last step) and eval/mean_J (median over
        episodes of the episode-averaged J), and appends them to <run>/eval.csv."""

        def __init__(self) -> None:
            super().__init__()
            self.next_at = saved.get("eval_next_at", 0)  # 0: evaluate before the first update
            self.env = None

        def _on_training_start(self) -> None:
            self._on_step()

        def _on_step(self) -> bool:
            if cfg.eval_freq and self.num_timesteps >= self.next_at:
                self.evaluate()
                while self.next_at <= self.num_timesteps:
                    self.next_at += cfg.eval_freq
            return True

        def evaluate(self) -> None:
            rows = evaluation_rows(self.model, cfg, self)
            final = float(np.median([r["J_final"] for r in rows]))
            mean = float(np.median([r["J_mean"] for r in rows]))
            self.logger.record("eval/final_J", final)
            self.logger.record("eval/mean_J", mean)
            path = run_dir / "eval.csv"
            new = not path.exists()
            with open(path, "a") as fh:
                if new:
                    fh.write(
                        "timesteps,final_J_median,mean_J_median,"
                        + ",".join(f"final_J_{cfg.eval_seed + e}" for e in range(cfg.eval_episodes))
                        + "\n"
                    )
                fh.write(
                    f"{self.num_timesteps},{final!r},{mean!r}," + ",".join(repr(r["J_final"]) for r in rows) + "\n"
                )

    class TimestepBar(BaseCallback):
        """A tqdm bar over the timesteps this run will really reach: PPO collects whole
        rollouts, so the end is total_timesteps rounded up to a whole rollout."""

        def _on_training_start(self) -> None:
            from tqdm.auto import tqdm

            env = self.model.get_env()
            assert env is not None  # PPO is built with its VecEnv
            self.num_envs = env.num_envs
            # SB3 types BaseCallback.model as BaseAlgorithm; here it is PPO, which has n_steps
            rollout = self.model.n_steps * self.num_envs  # pyright: ignore[reportAttributeAccessIssue]
            start = self.model.num_timesteps
            end = planned_end(cfg, rollout, start)
            self.bar = tqdm(total=end, initial=start, desc="timesteps", unit="step")

        def _on_step(self) -> bool:
            self.bar.update(self.num_envs)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    evaluation = PeriodicEvalCallback()
    callbacks = [CheckpointCallback(), ExtraLogsCallback(), evaluation]
    return callbacks + [TimestepBar()] if cfg.progress_bar else callbacks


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


def planned_end(cfg: TrainConfig, rollout: int, start: int) -> int:
    """The timestep count the run ends at: PPO collects whole rollouts of ``rollout`` steps."""
    return start + rollout * math.ceil(max(cfg.total_timesteps - start, 0) / rollout)


def evaluation_rows(model: Any, cfg: TrainConfig, cache: Any) -> list[dict[str, Any]]:
    """The periodic evaluation's episodes (seeds ``cfg.eval_seed + e``, ``cfg.eval_episodes`` of
    them) of the deterministic ``model`` with its frozen observation statistics: rows as
    `evaluate.run_episode` makes them. All episodes run as copies of one batched env where it
    applies (`batched_episodes.batched_unsupported`), the same rows as one ParallelEnv episode
    after the other; otherwise on a ParallelEnv kept in ``cache.env``."""
    from .batched_episodes import batched_unsupported, evaluation_vector_env, run_batched_episodes
    from .envs import make_parallel_env
    from .evaluate import run_episode
    from .imitation import learner_policy_per_copy

    vecnorm = model.get_vec_normalize_env()
    seeds = [cfg.eval_seed + e for e in range(cfg.eval_episodes)]
    if batched_unsupported(cfg.scenario, cfg.env_kwargs) is None:  # obs_features: validated, both batched
        return run_batched_episodes(
            lambda count: evaluation_vector_env(cfg.scenario, count, cfg.max_cycles, cfg.env_kwargs, cfg.obs_features),
            lambda venv: learner_policy_per_copy(model, vecnorm),
            seeds,
            num_envs=len(seeds),
        )
    if getattr(cache, "env", None) is None:
        cache.env = make_parallel_env(
            cfg.scenario, cfg.max_cycles, "team", cfg.env_kwargs, obs_features=cfg.obs_features
        )
    policy = learner_policy(model, vecnorm)
    return [run_episode(cache.env, policy, seed) for seed in seeds]


def vec_env_choice(cfg: TrainConfig) -> tuple[str, str | None]:
    """The SB3 adapter ``cfg.vec_env`` stands for, "batched" or "loop", and why "auto" fell back
    to "loop" (None where it did not). "auto" is batched where the batched env applies, with
    the shaping of training/shaping.py computed over the batch by training/batched_shaping.py.
    An explicit "batched" it cannot run is a ConfigError."""
    from .batched_episodes import batched_unsupported

    reason = batched_unsupported(cfg.scenario, cfg.env_kwargs)
    if cfg.vec_env == "batched" and reason is not None:
        raise ConfigError(f"TrainConfig.vec_env='batched': {reason}; use --vec-env loop")
    if cfg.vec_env == "loop":
        return "loop", None
    if reason is not None:
        return "loop", reason
    return "batched", None


def vec_env_kind(cfg: TrainConfig) -> str:
    """The SB3 adapter ``cfg.vec_env`` stands for: "batched" or "loop" (`vec_env_choice`)."""
    return vec_env_choice(cfg)[0]


def make_vec_env(cfg: TrainConfig) -> Any:
    """The SB3 VecEnv of `vec_env_kind`: `training.batched_vec_env.BatchedVecEnv` (all copies
    in one `supply_env.vector_env`) or `training.vec_env.ParallelEnvVecEnv` (a loop over
    ParallelEnvs); both give the same transitions."""
    from supply_env.batch_coverage import use_torch_friendly_threading

    from .batched_vec_env import make_batched_vec_env
    from .envs import env_factories
    from .vec_env import ParallelEnvVecEnv

    args = (cfg.n_envs, cfg.scenario, cfg.max_cycles, reward_argument(cfg.reward), cfg.env_kwargs)
    kind, fallback = vec_env_choice(cfg)
    if fallback is not None:
        print(f"note: --vec-env auto runs the loop adapter (training/vec_env.py): {fallback}", file=sys.stderr)
    if kind == "batched":
        use_torch_friendly_threading()  # numba's default OpenMP layer slows torch 10-80x
        return make_batched_vec_env(*args, cfg.cost_transform, cfg.log_eps, cfg.obs_features)
    return ParallelEnvVecEnv(env_factories(*args, cfg.cost_transform, cfg.log_eps, cfg.obs_features))


# --------------------------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------------------------
def train(cfg: TrainConfig, command: str = "") -> Path:
    """Run one training (or continue an interrupted one) and return the run folder."""
    import pickle

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import LinearSchedule, set_random_seed

    from . import checkpoints as ckpt
    from .vec_env import MaskedRolloutBuffer, MaskedVecNormalize, attach_active_mask

    # 1. seeding first (Python, NumPy, torch), and a fixed thread count for reproducibility;
    #    a resumed run restores the checkpoint's random states just before learning
    set_random_seed(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)

    vec_env_kind(cfg)  # a --vec-env that cannot run fails before the run folder is touched

    # 2. run folder (new, replaced with --overwrite, or resumed): resolved config + command line
    run_dir, resume, complete = prepare_run_folder(cfg)
    record_invocation(cfg, run_dir, command)
    if complete:
        print(f"note: {run_dir} is complete ({cfg.total_timesteps} timesteps); nothing to resume", file=sys.stderr)
        with atomic_path(run_dir / "learning_curves.png") as tmp:
            plot_learning_curves(run_dir, tmp, title=run_dir.name)
        return run_dir
    for name in ("model.json", "model.zip", "model.vecnormalize.pkl", "learning_curves.png"):
        (run_dir / name).unlink(missing_ok=True)  # a final model from before the checkpoint's future
    state = None
    if resume is not None:
        state = ckpt.load_state(resume)
        print(f"note: resuming {run_dir} from {resume.name} ({state['num_timesteps']} timesteps)", file=sys.stderr)
    ckpt.cut_logs(run_dir, state)

    # 3. vectorised env: every robot slot of every copy is one SB3 sub-env; a resumed run
    #    continues the checkpoint's env copies mid-episode
    venv: Any = make_vec_env(cfg)
    if state is not None:
        venv = ckpt.restore_env(state, venv)
    vecnorm_file = None if resume is None else Path(str(resume) + ckpt.VECNORM_SUFFIX)
    if vecnorm_file is not None and vecnorm_file.is_file():
        vecnorm = pickle.loads(vecnorm_file.read_bytes())  # SB3's VecNormalize.load, from the checked bytes
        vecnorm.set_venv(venv)
        vecnorm.training = True
        venv = vecnorm
    elif cfg.normalize_obs or cfg.normalize_reward:
        venv = MaskedVecNormalize(venv, norm_obs=cfg.normalize_obs, norm_reward=cfg.normalize_reward, gamma=cfg.gamma)

    # 4. model: new, or the checkpoint's (its saved hyperparameters, last observation and
    #    episode starts; force_reset=False keeps them so no episode is restarted)
    activation = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "elu": torch.nn.ELU}[cfg.activation]
    if resume is not None:
        exact = state is not None and state["env"] is not None
        model = PPO.load(str(resume) + MODEL_SUFFIX, env=venv, device=cfg.device, force_reset=not exact)
    else:
        learning_rate: Any = cfg.learning_rate
        if cfg.learning_rate_schedule == "linear":
            learning_rate = LinearSchedule(cfg.learning_rate, 0.0, 1.0)
        model = PPO(
            "MlpPolicy",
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
            policy_kwargs={
                "net_arch": {"pi": list(cfg.net_arch), "vf": list(cfg.net_arch)},
                "activation_fn": activation,
                "log_std_init": cfg.log_std_init,
            },
            seed=cfg.seed,
            device=cfg.device,
            verbose=cfg.verbose,
        )
    attach_active_mask(model)
    model.set_logger(ckpt.make_logger(run_dir, cfg.tensorboard, cfg.verbose, state))

    # 4a. optional second phase: weights and normalisation statistics of an earlier model
    if cfg.init_from is not None and resume is None:
        start_from_model(model, venv, Path(cfg.init_from), cfg.init_log_std)

    # 4b. optional warm start of the actor by imitation of a scripted teacher (DAgger),
    #     checkpointed (resumable) before PPO starts
    if cfg.bc_teacher is not None and resume is None:
        from .imitation import dagger_warm_start

        dagger_warm_start(cfg, model, run_dir)
        if cfg.bc_log_std is not None:
            with torch.no_grad():
                model.policy.log_std.fill_(cfg.bc_log_std)
        ckpt.save_checkpoint(
            model,
            run_dir / "checkpoints" / "ppo_0_bc",
            model_metadata(cfg, 0),
            ckpt.capture_state(model, run_dir, {}),
        )

    # 5. learn (whole rollouts: the run ends at total_timesteps rounded up to one)
    callbacks = make_callbacks(cfg, run_dir, state)
    rollout = model.n_steps * venv.num_envs
    end = planned_end(cfg, rollout, model.num_timesteps)
    if end != cfg.total_timesteps and model.num_timesteps < cfg.total_timesteps:
        print(
            f"note: PPO collects whole rollouts of {rollout} timesteps (n_steps x sub-envs): "
            f"this run ends at {end}, not total_timesteps={cfg.total_timesteps}",
            file=sys.stderr,
        )
    if state is not None:
        ckpt.restore_random_state(model, state)
    start = time.time()
    model.learn(
        total_timesteps=max(cfg.total_timesteps - model.num_timesteps, 0),
        callback=callbacks,
        progress_bar=False,  # TimestepBar counts the timesteps the run really reaches
        reset_num_timesteps=resume is None,
    )
    wall = time.time() - start
    model.logger.dump(step=model.num_timesteps)  # SB3 logs an update's losses only at the next dump

    # 6. final model + statistics + metadata (written last, atomically), learning curves
    meta = model_metadata(cfg, model.num_timesteps) | {
        "wall_time_s": round(wall, 1),
        "resumed_from": None if resume is None else resume.name,
    }
    ckpt.save_checkpoint(model, run_dir / "model", meta, None)
    model.logger.close()
    with atomic_path(run_dir / "learning_curves.png") as tmp:
        plot_learning_curves(run_dir, tmp, title=run_dir.name)
    venv.close()
    return run_dir


def main(argv: list[str] | None = None) -> int:
    """Console entry point (``supply-env train ...``); returns the exit status."""
    cfg = parse_args(argv)
    command = shlex.join(["supply-env", "train", *(sys.argv[1:] if argv is None else argv)])
    if cfg.backend == "rllib":
        from .rllib_backend import train as train_rllib  # imports ray (the rllib extra)

        run_dir = train_rllib(cfg, command=command)
    else:
        run_dir = train(cfg, command=command)
    print(f"run folder: {run_dir}")
    return 0


if __name__ == "__main__":  # through the console script's error handling (one line, exit 2)
    from supply_env.cli import main as cli_main

    raise SystemExit(cli_main(["train", *sys.argv[1:]]))
