"""Train the shared PPO policy with Ray RLlib (PPO on RLlib's new API stack): the scale-out path.

    supply-env train --backend rllib --scenario paper1 --bc-teacher none --num-env-runners 2
    supply-env train --backend rllib --ray-address 10.0.0.5:6379 --num-env-runners 16 ...

The SB3 path's ``TrainConfig`` mapped onto RLlib's ``PPOConfig`` (`rllib_ppo_config`,
`env_config`; `HONOURED`, `UNSUPPORTED`). One RLModule ("shared") acts for every robot; env
runners (Ray actors, on any node of the cluster) sample, the learner updates in this process.
Counts, the run folder's files, faults and resuming: docs/ray.md.

ray is imported inside the functions (the rllib extra lives in its own venv, ``.ci/run``; the
type checker of the main venv is told so at each import).
"""

from __future__ import annotations

import functools
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from supply_env.utils.files import atomic_path, atomic_write_text, load_json_bounded, remove_tree

from .config import ConfigError, TrainConfig
from .curves import plot_learning_curves
from .envs import env_arguments, make_parallel_env
from .rllib_policy import FINAL, META, SHARED
from .runs import (
    Schedule,
    append_csv,
    append_eval_row,
    cut_logs,
    eval_every,
    eval_line,
    eval_plan_lines,
    evaluation_rows,
    log_rows,
    model_metadata,
    planned_end,
    record_invocation,
    reference_levels,
    refuse_unsupported,
    report_interrupted,
    resume_command,
    run_folder,
    sigint_deferred,
    sigint_ignored,
    start_run_folder,
)

ENV_NAME = "supply_env_rllib"
"""Name the env creator is registered under with Ray Tune's registry."""

SAMPLE_TIMEOUT_S = 600.0
"""How long an iteration waits for a runner's ``sample()`` (RLlib's default is 60 s). A late
runner's samples are dropped, not waited for: a first call that compiles the kernels on a
loaded machine ran past 60 s. A dead runner does not wait for it (its call fails at once)."""

MAX_RUNNER_RESTARTS = 100
"""Times Ray re-creates a dead env runner (the actor's ``max_restarts``) before the run goes on
without it; RLlib's default is 1000."""

RESTART_DELAY_S = 1.0
"""RLlib's wait before a runner that raised exits to be re-created (its default 60 s); a killed
runner is re-created by Ray at once."""

HONOURED = frozenset(
    {
        *("scenario", "max_cycles", "reward", "cost_transform", "log_eps", "env_kwargs", "obs_features"),
        *("n_envs", "seed", "total_timesteps", "out_dir", "run_name", "checkpoint_freq", "eval_freq"),
        *("eval_episodes", "eval_seed", "resume", "overwrite", "progress_bar", "tensorboard", "torch_threads"),
        *("verbose", "hyperparams", "backend", "num_env_runners", "num_envs_per_env_runner", "ray_address"),
        *("learning_rate", "learning_rate_schedule", "n_steps", "batch_size", "n_epochs", "gamma"),
        *("gae_lambda", "clip_range", "ent_coef", "vf_coef", "max_grad_norm", "net_arch", "activation"),
        "log_std_init",
    }
)
"""TrainConfig fields this backend acts on (`rllib_ppo_config`, `env_config`, the run loop);
every other one is in `UNSUPPORTED` or `runs.DEPENDENT_FIELDS`."""

_VECNORM = "RLlib's PPO has no counterpart of SB3's VecNormalize here"
UNSUPPORTED = {
    "normalize_obs": (False, _VECNORM),
    "normalize_reward": (False, _VECNORM),
    "target_kl": (None, "RLlib stops no update early on a KL target (its KL term is a penalty)"),
    "bc_teacher": (None, "the DAgger warm start is the sb3 backend's (training/imitation.py)"),
    "init_from": (None, "starting from an SB3 model is the sb3 backend's"),
    "vec_env": ("auto", "it picks SB3's adapter; RLlib's env runners step their own copies"),
    "device": ("cpu", "the learner runs on the CPU of the driver"),
    "policy_arch": ("mlp", "the set policy is an SB3 features extractor (training/set_policy.py)"),
}
"""Fields without an RLlib counterpart: (the only value accepted, why). RLlib's semantics are
that value's (no observation or reward normalisation, no early stop, no warm start); the
fields that act only with one of them (`runs.DEPENDENT_FIELDS`) go with it."""

PROGRESS_FIELDS = (
    *("time/total_timesteps", "time/iterations", "time/env_steps", "time/agent_steps", "time/time_elapsed"),
    *("rollout/ep_rew_mean", "rollout/episodes", "train/explained_variance_active", "train/policy_loss"),
    *("train/value_loss", "train/entropy", "train/approx_kl", "train/learning_rate", "time/env_steps_per_s"),
    *("faults/env_runner_losses", "faults/env_runner_restarts", "faults/env_steps_lost_at_most"),
)
"""Columns of progress.csv: the names of the SB3 path's logger where one exists (so that
``curves.py`` plots both kinds of run)."""


def policy_mapping(agent_id: Any, episode: Any, **kwargs: Any) -> str:
    """Every robot acts with the shared module (parameter sharing)."""
    return SHARED


def check_config(cfg: TrainConfig) -> None:
    """Refuse (`runs.refuse_unsupported`) any `UNSUPPORTED` field set to something this backend would not do."""
    refuse_unsupported(cfg, "rllib", UNSUPPORTED, "sb3")


def slots_of(cfg: TrainConfig) -> int:
    """Robot slots per env step (``len(possible_agents)``): timesteps per env step."""
    env = make_parallel_env(cfg.scenario, cfg.max_cycles, "team", cfg.env_kwargs)
    try:
        return len(env.possible_agents)
    finally:
        env.close()


def runner_torch_threads(threads: int, **kwargs: Any) -> None:
    """RLlib's ``on_environment_created`` callback: torch's thread count in each env runner
    (``torch_threads``; torch's default, one per core, slows small MLPs on a shared CPU)."""
    import torch

    torch.set_num_threads(threads)


def env_config(cfg: TrainConfig) -> dict[str, Any]:
    """What every env runner needs to build its env copies (`rllib_env.SupplyMultiAgentEnv`):
    `envs.env_arguments` (the SB3 path's env, shaping and observation features included), the
    seed and the copies per runner."""
    return env_arguments(cfg) | {"seed": cfg.seed, "copies": cfg.num_envs_per_env_runner}


def minibatch_size(cfg: TrainConfig) -> int:
    """``batch_size``, at most the update's ``n_steps * n_envs`` env steps: RLlib's PPOConfig
    checks the minibatch (rows, robot transitions) against the train batch (env steps)."""
    return min(cfg.batch_size, cfg.n_steps * cfg.n_envs)


def rllib_ppo_config(cfg: TrainConfig, slots: int) -> Any:
    """RLlib's ``PPOConfig`` for ``cfg``: SB3's PPO loss (clipped surrogate, unclipped value loss,
    no KL penalty, global-norm gradient clipping) with a state-independent log std as SB3's."""
    from ray.rllib.algorithms.ppo import PPOConfig  # pyright: ignore[reportMissingImports]
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig  # pyright: ignore[reportMissingImports]
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec  # pyright: ignore[reportMissingImports]
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec  # pyright: ignore[reportMissingImports]

    batch_env_steps = cfg.n_steps * cfg.n_envs  # SB3's rollout: n_steps per env copy
    learning_rate: Any = cfg.learning_rate
    if cfg.learning_rate_schedule == "linear":  # piecewise-linear in sampled env steps, as SB3's in timesteps
        learning_rate = [[0, cfg.learning_rate], [max(cfg.total_timesteps // slots, 1), 0.0]]
    model = DefaultModelConfig(
        fcnet_hiddens=list(cfg.net_arch),
        fcnet_activation=cfg.activation,
        vf_share_layers=False,  # SB3's separate policy and value networks
        free_log_std=True,  # SB3's state-independent log std (set to log_std_init in `set_log_std`)
    )
    return (
        PPOConfig()
        .framework("torch")
        .environment(ENV_NAME, env_config=env_config(cfg))
        .env_runners(
            num_env_runners=cfg.num_env_runners,
            num_envs_per_env_runner=cfg.num_envs_per_env_runner,
            rollout_fragment_length="auto",  # the batch split over the runners and their copies
            sample_timeout_s=SAMPLE_TIMEOUT_S,
        )
        .fault_tolerance(
            restart_failed_env_runners=True,
            ignore_env_runner_failures=False,
            max_num_env_runner_restarts=MAX_RUNNER_RESTARTS,
            delay_between_env_runner_restarts_s=RESTART_DELAY_S,
        )
        .learners(num_learners=0)  # the learner runs in this (the driver's) process
        .multi_agent(policies={SHARED}, policy_mapping_fn=policy_mapping)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={SHARED: RLModuleSpec(model_config=model)}))
        .training(
            lr=learning_rate,
            gamma=cfg.gamma,
            lambda_=cfg.gae_lambda,
            clip_param=cfg.clip_range,
            vf_clip_param=float("inf"),  # SB3 clips no value loss by default
            use_kl_loss=False,
            entropy_coeff=cfg.ent_coef,
            vf_loss_coeff=cfg.vf_coef,
            grad_clip=cfg.max_grad_norm,
            grad_clip_by="global_norm",
            train_batch_size_per_learner=batch_env_steps,
            minibatch_size=minibatch_size(cfg),  # rows of the shared module: robot transitions, as SB3's
            num_epochs=cfg.n_epochs,
        )
        .callbacks(on_environment_created=functools.partial(runner_torch_threads, cfg.torch_threads))
        .debugging(seed=cfg.seed)
    )


def complete_checkpoints(run_dir: Path) -> list[tuple[int, Path]]:
    """(timesteps, folder) of the run's complete checkpoints (their ``.json`` written last), oldest first."""
    found = []
    for meta in (run_dir / "checkpoints").glob("rllib_*.json"):
        folder = meta.with_suffix("")
        if folder.is_dir() and (folder / META).is_file():
            try:
                found.append((int(load_json_bounded(meta, what="checkpoint metadata")["num_timesteps"]), folder))
            except (ValueError, KeyError, json.JSONDecodeError):
                continue  # cut by a kill while written: incomplete
    return sorted(found)


def prepare_run_folder(cfg: TrainConfig) -> tuple[Path, Path | None, bool]:
    """The run folder (created, or checked for ``--resume``), the checkpoint to resume from
    (None: a new run) and whether the run is already complete. Never reuses a folder silently."""
    run_dir = run_folder(cfg, "rllib")
    has_config = (run_dir / "config.yaml").is_file()
    if cfg.resume is None or not has_config:
        start_run_folder(cfg, run_dir)
        return run_dir, None, False
    final = run_dir / (FINAL + ".json")
    if (
        final.is_file()
        and load_json_bounded(final, what="model metadata").get("num_timesteps", -1) >= cfg.total_timesteps
    ):
        return run_dir, None, True
    checkpoints = complete_checkpoints(run_dir)
    if not checkpoints:
        raise ConfigError(
            f"TrainConfig.resume: {str(run_dir)!r} has no complete RLlib checkpoint (checkpoint_freq "
            f"{cfg.checkpoint_freq}); start it again with --overwrite instead of --resume"
        )
    keep = {p for _, folder in checkpoints for p in (folder, folder.with_suffix(".json"))}
    for other in (run_dir / "checkpoints").iterdir():  # a killed run's partial checkpoint
        if other not in keep:
            remove_tree(other)
    return run_dir, checkpoints[-1][1], False


def run_metadata(cfg: TrainConfig, counts: Counts, rows: dict[str, int]) -> dict[str, Any]:
    """`runs.model_metadata` (what evaluation needs to rebuild the training env), the `Counts`
    reached and the log rows written by then (cut back to on resume)."""
    import ray  # pyright: ignore[reportMissingImports]

    copies = max(cfg.num_env_runners, 1) * cfg.num_envs_per_env_runner
    first = cfg.seed + (
        cfg.num_envs_per_env_runner if cfg.num_env_runners else 0
    )  # runner w seeds its copies from seed + w * copies
    meta = model_metadata(cfg, counts.timesteps, range(first, first + copies)) | {"counts": asdict(counts)}
    return meta | {"backend": "rllib", "ray_version": ray.__version__, "log_rows": dict(rows)}


def save_checkpoint(algo: Any, folder: Path, meta: dict[str, Any]) -> None:
    """``Algorithm.save_to_path`` into ``<folder>.partial`` with `META` inside, renamed to
    ``folder``; ``<folder>.json`` is written last (a checkpoint without it is incomplete)."""
    partial = folder.with_name(folder.name + ".partial")
    remove_tree(partial)
    remove_tree(folder.with_suffix(".json"))
    algo.save_to_path(str(partial.resolve()))
    text = json.dumps(meta, indent=2) + "\n"
    atomic_write_text(partial / META, text)
    remove_tree(folder)
    os.replace(partial, folder)
    atomic_write_text(folder.with_suffix(".json"), text)


def progress_row(result: dict[str, Any], slots: int, counts: Counts) -> dict[str, Any]:
    """One progress.csv row from an ``Algorithm.train()`` result and the run's `Counts` (NaN
    where RLlib reported nothing, e.g. no episode ended in the iteration). The env steps are
    those the runners returned, which are those the learner trained on: RLlib counts a runner's
    steps from the metrics it returns with its samples, so a runner killed in ``sample()``
    adds neither (its at most `Loop.fragment_env_steps` are re-sampled by the others)."""
    runners = result.get("env_runners", {})
    learner = result.get("learners", {}).get(SHARED, {})
    env_steps = int(result.get("num_env_steps_sampled_lifetime", runners.get("num_env_steps_sampled_lifetime", 0)))
    agent_steps = runners.get("num_agent_steps_sampled_lifetime", {})
    returns = list(runners.get("agent_episode_returns_mean", {}).values())
    nan = float("nan")
    values = {
        "time/total_timesteps": env_steps * slots,
        "time/iterations": int(result.get("training_iteration", 0)),  # RLlib's, restored on resume
        "time/env_steps": env_steps,
        "time/agent_steps": int(sum(agent_steps.values())) if isinstance(agent_steps, dict) else int(agent_steps),
        "time/time_elapsed": round(counts.elapsed_s, 3),
        "rollout/ep_rew_mean": float(np.mean(returns)) if returns else nan,  # per robot, as SB3's per slot
        "rollout/episodes": int(runners.get("num_episodes_lifetime", 0)),
        "train/explained_variance_active": float(learner.get("vf_explained_var", nan)),
        "train/policy_loss": float(learner.get("policy_loss", nan)),
        "train/value_loss": float(learner.get("vf_loss", nan)),
        "train/entropy": float(learner.get("entropy", nan)),
        "train/approx_kl": float(learner.get("mean_kl_loss", nan)),
        "train/learning_rate": float(learner.get("default_optimizer_learning_rate", nan)),
        "time/env_steps_per_s": float(runners.get("num_env_steps_sampled", 0))
        / max(result.get("time_this_iter_s", nan), 1e-9),
        "faults/env_runner_losses": counts.losses,
        "faults/env_runner_restarts": counts.restarts,
        "faults/env_steps_lost_at_most": counts.lost_at_most,
    }
    return {k: values[k] for k in PROGRESS_FIELDS}


def periodic_eval(cfg: TrainConfig, module: Any, timesteps: int, run_dir: Path, env_cache: dict) -> dict[str, float]:
    """`runs.evaluation_rows` of the deterministic shared module, one eval.csv row (`runs.append_eval_row`)."""
    from .evaluate import PolicyEntry
    from .rllib_policy import RLlibPolicy

    entry = PolicyEntry("rllib", model=RLlibPolicy(module, deterministic=True), obs_features=cfg.obs_features)
    return append_eval_row(run_dir, cfg, timesteps, evaluation_rows(entry, cfg, env_cache))


def set_log_std(algo: Any, value: float) -> None:
    """The free log std of a new run's policy (RLlib starts it at 0) to ``value``, on the learner
    and then on every env runner."""
    import torch

    def assign(learner: Any) -> None:
        with torch.no_grad():
            learner.module[SHARED].pi.log_std.fill_(value)

    algo.learner_group.foreach_learner(assign)
    algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group, inference_only=True)


def check_address(address: str | None, timeout: float = 10.0) -> None:
    """A ``host:port`` Ray address accepts connections (ray.init itself retries for minutes)."""
    import socket

    if address is None or address == "auto" or "://" in address:  # "auto", ray:// (Ray Client): Ray's own checks
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"TrainConfig.ray_address must be host:port, 'auto' or ray://host:port, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as error:
        raise ConfigError(
            f"TrainConfig.ray_address: no Ray cluster answers at {address!r} ({error}); start one with "
            "'ray start --head' (docs/ray.md)"
        ) from error


GUARD = """
import os, signal, sys, threading, time
driver, seen, said = int(sys.argv[1]), {}, []
def table():
    rows = {}
    for name in filter(str.isdigit, os.listdir("/proc")):
        try:
            rows[int(name)] = open(f"/proc/{name}/stat").read().rsplit(")", 1)[1].split()
        except OSError:
            pass
    return rows
threading.Thread(target=lambda: said.append(sys.stdin.read()), daemon=True).start()
while not said:
    rows, frontier, below = table(), [driver], set()
    while frontier:
        parent = str(frontier.pop())
        for pid, fields in rows.items():
            if fields[1] == parent and pid not in below and pid != os.getpid():
                below.add(pid)
                seen[pid] = fields[19]
                frontier.append(pid)
    time.sleep(1.0)
if said[0] != "stopped":
    for pid, started in seen.items():
        if table().get(pid, [""] * 20)[19] == started:
            os.kill(pid, signal.SIGKILL)
"""
"""The guard of a local Ray (`start_ray`), run as ``python -c GUARD <driver pid>`` in a session
of its own: every second it notes the processes below the driver (Ray's GCS, raylet, agents and
workers; pid and start time). If its stdin closes without ``stopped`` (the driver was killed,
so no ``ray.shutdown`` ran) it SIGKILLs those still alive: without it, Ray's dashboard and
runtime-env agents outlive a SIGKILLed driver. Linux (/proc); elsewhere no guard is started."""


def start_ray(cfg: TrainConfig) -> Callable[[], None] | None:
    """Join the cluster at ``cfg.ray_address`` or start a local Ray (with its `GUARD`); the
    function that stops what this call started (None: Ray was running already). numba's
    threading layer is set in every worker."""
    import subprocess

    import ray  # pyright: ignore[reportMissingImports]

    if ray.is_initialized():
        return None
    env_vars = {"NUMBA_THREADING_LAYER": "workqueue", "OPENBLAS_NUM_THREADS": "1"}
    try:
        ray.init(
            address=cfg.ray_address,
            include_dashboard=False,
            log_to_driver=cfg.verbose > 0,
            runtime_env={"env_vars": env_vars},
        )
    except ConnectionError as error:
        raise ConfigError(
            f"TrainConfig.ray_address: cannot join a Ray cluster at {cfg.ray_address!r} ({error})"
        ) from error
    guard = None
    if cfg.ray_address is None and Path("/proc/self/stat").is_file():
        command = [sys.executable, "-c", GUARD, str(os.getpid())]
        guard = subprocess.Popen(command, stdin=subprocess.PIPE, text=True, start_new_session=True)

    def stop() -> None:
        ray.shutdown()
        if guard is not None:
            guard.communicate("stopped", timeout=60)

    return stop


STOP_NOTICE = "stopping after this iteration and saving a checkpoint (Ctrl-C again: stop now, without it)"


@dataclass
class Counts:
    """What the run has done, kept in each checkpoint's metadata (``counts``): env steps
    trained on (timesteps: times the robot slots), runners lost and re-created, the env steps
    the losses may have taken (`Loop.fragment_env_steps` each), seconds, the last evaluation."""

    timesteps: int = 0
    env_steps: int = 0
    losses: int = 0
    restarts: int = 0
    lost_at_most: int = 0
    elapsed_s: float = 0.0
    evaluated_at: int = -1

    @classmethod
    def of(cls, meta: dict[str, Any] | None) -> Counts:
        """The counts of a checkpoint's metadata (None: a new run; a checkpoint of an older
        version holds the first two)."""
        if meta is None:
            return cls()
        return cls(**meta["counts"]) if "counts" in meta else cls(meta["num_timesteps"], meta["env_steps"])


class Loop:
    """The training loop of one process: `algo.train()` iterations, each logged (progress.csv,
    TensorBoard, the bar), evaluated and checkpointed on its schedule (`runs.eval_every`,
    ``checkpoint_freq``), as the SB3 path; a Ctrl-C ends it at the next iteration boundary."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, algo: Any, meta: dict[str, Any] | None) -> None:
        self.cfg, self.run_dir, self.algo = cfg, run_dir, algo
        self.slots = slots_of(cfg)
        self.counts = Counts.of(meta)
        self.start = self.counts.timesteps
        self.end = planned_end(cfg.total_timesteps, cfg.n_steps * cfg.n_envs * self.slots, self.start)
        self.checkpoints = Schedule.after(cfg.checkpoint_freq, self.start)
        self.evaluations = Schedule.after(eval_every(cfg.eval_freq, cfg.total_timesteps), self.start)
        self.at_boundary = True
        self.restarts0 = self.counts.restarts  # restarts before this process (its algo counts from 0)
        self.healthy = set(algo.env_runner_group.healthy_env_runner_ids())
        self.env_cache: dict[str, Any] = {}
        self.references: dict[str, tuple[float, float]] = {}
        self.writer: Any = None
        if cfg.tensorboard:
            from tensorboardX import SummaryWriter  # pyright: ignore[reportMissingImports]

            purge = None if meta is None else self.start + 1
            self.writer = SummaryWriter(str(run_dir / "tb"), purge_step=purge)
        self.bar: Any = None
        self.clock = self.sampled_at = time.time()

    def plan_lines(self) -> list[str]:
        """What the run will do: the batch of an iteration, its split over the runners, the
        fault handling, and `runs.eval_plan_lines`."""
        cfg, batch = self.cfg, self.cfg.n_steps * self.cfg.n_envs
        runners = (
            f"{cfg.num_env_runners} env runners x {cfg.num_envs_per_env_runner} copies"
            if cfg.num_env_runners
            else "the driver"
        )
        lines = [
            f"training: an iteration samples {batch} env steps (n_steps x n_envs) = {batch * self.slots} timesteps "
            f"({self.slots} robot slots) in {runners}; a lost runner is restarted, its unreturned samples re-sampled"
        ]
        if self.end != cfg.total_timesteps and self.start < cfg.total_timesteps:
            lines.append(
                f"note: whole iterations: this run ends at about {self.end}, not total_timesteps={cfg.total_timesteps}"
            )
        return lines + eval_plan_lines(cfg, self.start)

    def run(self) -> Counts:
        """Iterate to ``total_timesteps`` (evaluating first for a new run and last at the end)."""
        for line in self.plan_lines():
            print(line, file=sys.stderr)
        self.references = reference_levels(self.cfg, self.run_dir)
        if self.cfg.progress_bar:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.end, initial=self.start, desc="timesteps", unit="step")
        try:
            with sigint_deferred(STOP_NOTICE):
                if self.start == 0 and self.evaluations.every:
                    self.evaluate()
            while self.counts.timesteps < self.cfg.total_timesteps:
                with sigint_deferred(STOP_NOTICE):
                    self.iterate()
            with sigint_deferred(STOP_NOTICE):
                if self.evaluations.every and self.counts.evaluated_at != self.counts.timesteps:
                    self.evaluate()
        except KeyboardInterrupt:
            self.close()
            self.save_interrupted()
            raise
        self.close()
        return self.counts

    def iterate(self) -> None:
        """One ``algo.train()``: a progress row, then the evaluation and checkpoint if due."""
        self.at_boundary = False
        result = self.algo.train()
        counts = self.counts
        counts.elapsed_s += time.time() - self.clock
        self.clock = time.time()
        group = self.algo.env_runner_group
        healthy = set(group.healthy_env_runner_ids())
        lost = len(self.healthy - healthy)  # taken out of service in this iteration
        counts.losses, counts.lost_at_most = (
            counts.losses + lost,
            counts.lost_at_most + lost * self.fragment_env_steps(),
        )
        counts.restarts = self.restarts0 + int(group.num_remote_worker_restarts())
        self.healthy = healthy
        row = progress_row(result, self.slots, counts)
        self.at_boundary = True
        if row["time/env_steps"] == counts.env_steps:  # every runner lost: no update; wait for Ray to re-create one
            if time.time() - self.sampled_at > SAMPLE_TIMEOUT_S:
                raise ConnectionError(
                    f"no env runner has sampled for {SAMPLE_TIMEOUT_S:.0f} s ({counts.losses} lost, "
                    f"{counts.restarts} re-created); continue with: {resume_command(self.run_dir)}"
                )
            return
        self.sampled_at = time.time()
        if self.bar is not None:
            self.bar.total = max(self.bar.total, row["time/total_timesteps"])
            self.bar.update(row["time/total_timesteps"] - counts.timesteps)
        counts.timesteps, counts.env_steps = int(row["time/total_timesteps"]), int(row["time/env_steps"])
        append_csv(self.run_dir / "progress.csv", row)
        self.log({k: v for k, v in row.items() if isinstance(v, (int, float)) and np.isfinite(v)})
        if self.evaluations.due(counts.timesteps):
            self.evaluate()
        if self.checkpoints.due(counts.timesteps):
            self.save(self.run_dir / "checkpoints" / f"rllib_{counts.timesteps}")

    def fragment_env_steps(self) -> int:
        """Env steps one runner samples per ``sample()`` call: what a runner killed in one takes with it, at most."""
        config = self.algo.config
        runners = range(1, max(config.num_env_runners, 1) + 1)
        return max(int(config.get_rollout_fragment_length(w)) for w in runners) * config.num_envs_per_env_runner

    def evaluate(self) -> None:
        """`periodic_eval` now, printed against the reference levels (`runs.eval_line`)."""
        timesteps = self.counts.timesteps
        scalars = periodic_eval(self.cfg, self.algo.get_module(SHARED), timesteps, self.run_dir, self.env_cache)
        self.counts.evaluated_at = timesteps
        line = eval_line(timesteps, scalars, self.references)
        if self.bar is not None:
            self.bar.write(line, file=sys.stderr)
        else:
            print(line, file=sys.stderr)
        self.log(scalars)

    def log(self, scalars: dict[str, float]) -> None:
        if self.writer is not None:
            for key, value in scalars.items():
                self.writer.add_scalar(key, value, global_step=self.counts.timesteps)
            self.writer.flush()

    def save(self, folder: Path) -> None:
        """A checkpoint of the algorithm now (an iteration boundary) with the run's counts."""
        meta = run_metadata(self.cfg, self.counts, log_rows(self.run_dir))
        save_checkpoint(self.algo, folder, meta)

    def save_interrupted(self) -> None:
        """After a Ctrl-C: the checkpoint of this iteration boundary (unless on disk already, or
        the interrupt came inside an iteration), and how to continue (`runs.resume_command`)."""
        timesteps = self.counts.timesteps
        folder = self.run_dir / "checkpoints" / f"rllib_{timesteps}"
        with sigint_ignored():
            if self.at_boundary and timesteps > 0 and folder not in dict(complete_checkpoints(self.run_dir)).values():
                self.save(folder)
        found = complete_checkpoints(self.run_dir)
        saved = (found[-1][0], str(found[-1][1])) if found else None
        which = "this iteration boundary" if saved and saved[0] == timesteps else "the latest complete one"
        report_interrupted(self.run_dir, timesteps, saved, "checkpoint", which)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        if "env" in self.env_cache:
            self.env_cache.pop("env").close()


def cut_back(run_dir: Path, resume: Path | None) -> dict[str, Any] | None:
    """Remove what lies after the checkpoint a run resumes from (the final model, the logs'
    later rows, TensorBoard of a new run) and return that checkpoint's metadata (None: new run)."""
    for name in (FINAL, FINAL + ".json", "learning_curves.png"):
        remove_tree(run_dir / name)
    meta = None if resume is None else load_json_bounded(resume.with_suffix(".json"), what="checkpoint metadata")
    cut_logs(run_dir, None if meta is None else meta["log_rows"])
    return meta


def build_algo(cfg: TrainConfig, run_dir: Path, resume: Path | None, meta: dict[str, Any] | None) -> Any:
    """The PPO algorithm of `rllib_ppo_config`: restored from ``resume``, or new with its log std set."""
    from ray.tune.registry import register_env  # pyright: ignore[reportMissingImports]

    from .rllib_env import SupplyMultiAgentEnv

    register_env(ENV_NAME, SupplyMultiAgentEnv)
    algo = rllib_ppo_config(cfg, slots_of(cfg)).build_algo()
    if resume is not None and meta is not None:
        algo.restore_from_path(str(resume.resolve()))
        print(f"note: resuming {run_dir} from {resume.name} ({meta['num_timesteps']} timesteps)", file=sys.stderr)
    elif cfg.log_std_init != 0.0:
        set_log_std(algo, cfg.log_std_init)
    return algo


def train(cfg: TrainConfig, command: str = "") -> Path:
    """Run one RLlib training (or continue an interrupted one) and return the run folder."""
    os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")  # the kernels and torch in one process
    import ray  # noqa: F401  # pyright: ignore[reportMissingImports]  (without the rllib extra: fail before anything is written)
    import torch

    check_config(cfg)
    check_address(cfg.ray_address)
    run_dir, resume, complete = prepare_run_folder(cfg)
    record_invocation(cfg, run_dir, command)
    if cfg.batch_size > minibatch_size(cfg):
        print(
            f"note: RLlib's minibatch is at most the update's {minibatch_size(cfg)} env steps (n_steps x n_envs): "
            f"minibatch_size {minibatch_size(cfg)}, not batch_size={cfg.batch_size}",
            file=sys.stderr,
        )
    if complete:
        print(f"note: {run_dir} is complete ({cfg.total_timesteps} timesteps); nothing to resume", file=sys.stderr)
        return run_dir
    meta = cut_back(run_dir, resume)
    torch.set_num_threads(cfg.torch_threads)  # the learner's (and a local env runner's) process
    try:
        stop = start_ray(cfg)
    except ConfigError:
        if resume is None:
            remove_tree(run_dir)  # nothing but the config written: no run to keep
        raise
    algo = None
    try:
        algo = build_algo(cfg, run_dir, resume, meta)
        loop = Loop(cfg, run_dir, algo, meta)
        wall = time.time()
        loop.run()
        final = run_metadata(cfg, loop.counts, log_rows(run_dir)) | {
            "wall_time_s": round(time.time() - wall, 1),
            "resumed_from": None if resume is None else resume.name,
        }
        save_checkpoint(algo, run_dir / FINAL, final)
    finally:
        if algo is not None:
            algo.stop()
        if stop is not None:
            stop()
    with atomic_path(run_dir / "learning_curves.png") as tmp:
        plot_learning_curves(run_dir, tmp, title=run_dir.name)
    return run_dir
