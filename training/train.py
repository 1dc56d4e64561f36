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
    command.txt            the exact command line
    progress.csv, tb/      SB3 logger output (CSV and TensorBoard)
    checkpoints/ppo_<t>.{zip,vecnormalize.pkl,json}
    model.zip, model.vecnormalize.pkl, model.json   final model, normalisation statistics, metadata
    learning_curves.png

``model.json`` holds what evaluation needs to rebuild the env the model was trained on
(scenario, max_cycles, reward, env_kwargs). Time steps are SB3's: one per agent slot per env
step, padding slots of smaller teams included.
"""

from __future__ import annotations

import datetime as _dt
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .config import (
    TrainConfig,
    load_hyperparams,
    parse,
    reward_argument,
    to_dict,
    validate_train,
)
from .curves import plot_learning_curves
from .imitation import learner_policy

MODEL_SUFFIX = ".zip"
VECNORM_SUFFIX = ".vecnormalize.pkl"
META_SUFFIX = ".json"
COST_INFO_KEYS = ("team_cost", "total_cost", "J")
"""Per-agent ``info`` keys searched (in order) for the team cost J logged as rollout/final_J."""


def parse_args(argv: list[str] | None = None) -> TrainConfig:
    """TrainConfig from the command line, with the scenario's YAML hyperparameters underneath."""

    def yaml_layer(cli: dict[str, Any]) -> dict[str, Any]:
        scenario = cli.get("scenario", TrainConfig.scenario)
        return load_hyperparams(scenario, cli.get("hyperparams"))

    cfg = parse(
        TrainConfig, argv, prog="supply-env train", description=(__doc__ or "").split("\n\n")[0], layers=yaml_layer
    )
    return validate_train(cfg)


# --------------------------------------------------------------------------------------------
# saving and loading a model with its normalisation statistics
# --------------------------------------------------------------------------------------------
def stem_of(path: str | Path) -> Path:
    """``runs/x/model.zip`` -> ``runs/x/model`` (the common stem of the three files)."""
    path = Path(path)
    return path.with_suffix("") if path.suffix == MODEL_SUFFIX else path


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
        "seed": cfg.seed,
        "num_timesteps": int(num_timesteps),
        "training_seeds": [cfg.seed + c for c in range(cfg.n_envs)],
    }


def save_model(model: Any, stem: str | Path, meta: dict[str, Any]) -> Path:
    """Save ``<stem>.zip``, ``<stem>.vecnormalize.pkl`` (if normalising) and ``<stem>.json``."""
    stem = stem_of(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    model.save(str(stem) + MODEL_SUFFIX)
    vecnorm = model.get_vec_normalize_env()
    if vecnorm is not None:
        vecnorm.save(str(stem) + VECNORM_SUFFIX)
    Path(str(stem) + META_SUFFIX).write_text(json.dumps(meta, indent=2) + "\n")
    return Path(str(stem) + MODEL_SUFFIX)


# --------------------------------------------------------------------------------------------
# callbacks
# --------------------------------------------------------------------------------------------
def make_callbacks(cfg: TrainConfig, run_dir: Path) -> list[Any]:
    """Checkpointing and the extra logs (final team cost, masked explained variance)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.utils import explained_variance

    from .vec_env import MaskedRolloutBuffer

    class CheckpointCallback(BaseCallback):
        """Every ``checkpoint_freq`` timesteps: model + VecNormalize statistics + metadata."""

        def __init__(self) -> None:
            super().__init__()
            self.next_at = cfg.checkpoint_freq

        def _on_step(self) -> bool:
            if cfg.checkpoint_freq and self.num_timesteps >= self.next_at:
                stem = run_dir / "checkpoints" / f"ppo_{self.num_timesteps}"
                save_model(self.model, stem, model_metadata(cfg, self.num_timesteps))
                while self.next_at <= self.num_timesteps:
                    self.next_at += cfg.checkpoint_freq
            return True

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
            self.next_at = cfg.eval_freq
            self.env = None

        def _on_training_start(self) -> None:
            self.evaluate()

        def _on_step(self) -> bool:
            if cfg.eval_freq and self.num_timesteps >= self.next_at:
                self.evaluate()
                while self.next_at <= self.num_timesteps:
                    self.next_at += cfg.eval_freq
            return True

        def evaluate(self) -> None:
            if not cfg.eval_freq:
                return
            from .envs import make_parallel_env
            from .evaluate import run_episode

            if self.env is None:
                self.env = make_parallel_env(cfg.scenario, cfg.max_cycles, reward_argument(cfg.reward), cfg.env_kwargs)
            policy = learner_policy(self.model, self.model.get_vec_normalize_env())
            rows = [run_episode(self.env, policy, cfg.eval_seed + e) for e in range(cfg.eval_episodes)]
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

    return [CheckpointCallback(), ExtraLogsCallback(), PeriodicEvalCallback()]


def make_logger(cfg: TrainConfig, run_dir: Path) -> Any:
    """SB3 logger: progress.csv in the run folder, TensorBoard events in <run>/tb, stdout if verbose."""
    from stable_baselines3.common.logger import Logger, make_output_format

    outputs = [make_output_format("csv", str(run_dir))]
    if cfg.tensorboard:
        outputs.append(make_output_format("tensorboard", str(run_dir / "tb")))
    if cfg.verbose:
        outputs.append(make_output_format("stdout", str(run_dir)))
    return Logger(folder=str(run_dir), output_formats=outputs)


# --------------------------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------------------------
def train(cfg: TrainConfig, command: str = "") -> Path:
    """Run one training and return the run folder."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import LinearSchedule, set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    from .envs import env_factories
    from .vec_env import (
        MaskedRolloutBuffer,
        MaskedVecNormalize,
        ParallelEnvVecEnv,
        attach_active_mask,
    )

    # 1. seeding first (Python, NumPy, torch), and a fixed thread count for reproducibility
    set_random_seed(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)

    # 2. run folder: resolved config + exact command line
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    run_name = cfg.run_name or f"{cfg.scenario}__ppo__{cfg.seed}__{stamp}"
    run_dir = Path(cfg.out_dir) / run_name
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
    (run_dir / "command.txt").write_text(f"{command or shlex.join(sys.argv)}\n# process: {shlex.join(sys.argv)}\n")

    # 3. vectorised env: every robot slot of every copy is one SB3 sub-env
    venv: Any = ParallelEnvVecEnv(
        env_factories(
            cfg.n_envs,
            cfg.scenario,
            cfg.max_cycles,
            reward_argument(cfg.reward),
            cfg.env_kwargs,
            cfg.cost_transform,
            cfg.log_eps,
        )
    )
    if cfg.resume is not None and Path(str(stem_of(cfg.resume)) + VECNORM_SUFFIX).is_file():
        venv = VecNormalize.load(str(stem_of(cfg.resume)) + VECNORM_SUFFIX, venv)
        venv.training = True
    elif cfg.normalize_obs or cfg.normalize_reward:
        venv = MaskedVecNormalize(venv, norm_obs=cfg.normalize_obs, norm_reward=cfg.normalize_reward, gamma=cfg.gamma)

    # 4. model: new, or resumed from a checkpoint (its saved hyperparameters win)
    activation = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "elu": torch.nn.ELU}[cfg.activation]
    if cfg.resume is not None:
        model = PPO.load(cfg.resume, env=venv, device=cfg.device)
        model.set_random_seed(cfg.seed)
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
    model.set_logger(make_logger(cfg, run_dir))

    # 4b. optional warm start of the actor by imitation of a scripted teacher (DAgger)
    if cfg.bc_teacher is not None and cfg.resume is None:
        from .imitation import dagger_warm_start

        dagger_warm_start(cfg, model, run_dir)
        if cfg.bc_log_std is not None:
            with torch.no_grad():
                model.policy.log_std.fill_(cfg.bc_log_std)
        save_model(model, run_dir / "checkpoints" / "ppo_0_bc", model_metadata(cfg, 0))

    # 5. learn
    start = time.time()
    remaining = max(cfg.total_timesteps - model.num_timesteps, 0)
    model.learn(
        total_timesteps=remaining,
        callback=make_callbacks(cfg, run_dir),
        progress_bar=cfg.progress_bar,
        reset_num_timesteps=cfg.resume is None,
    )
    wall = time.time() - start
    model.logger.dump(step=model.num_timesteps)  # SB3 logs an update's losses only at the next dump

    # 6. final model + statistics + metadata, learning curves
    meta = model_metadata(cfg, model.num_timesteps) | {"wall_time_s": round(wall, 1)}
    save_model(model, run_dir / "model", meta)
    model.logger.close()
    plot_learning_curves(run_dir, run_dir / "learning_curves.png", title=run_name)
    venv.close()
    return run_dir


def main(argv: list[str] | None = None) -> int:
    """Console entry point (``supply-env train ...``); returns the exit status."""
    cfg = parse_args(argv)
    command = shlex.join(["supply-env", "train", *(sys.argv[1:] if argv is None else argv)])
    run_dir = train(cfg, command=command)
    print(f"run folder: {run_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
