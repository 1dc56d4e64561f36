"""Evaluate learned and scripted policies on the same seeded episodes, and compare them.

    supply-env evaluate --policies default qp qp-hidden lloyd stationary random --episodes 50
    supply-env evaluate --policies runs/<run>/model.zip qp --scenario paper1 --seed 10000

Policies (`resolve_policy`): a model ``.zip`` or a committed model's name (`NAMED_MODELS`), an
RLlib run folder or checkpoint (``rllib_policy.py``), a BenchMARL checkpoint
(``benchmarl:<experiment>/checkpoints/checkpoint_<n>.pt``, ``benchmarl_policy.py``), the
scripted `SCRIPTED`, or a Python callable (`evaluate`). Episode ``e`` of every policy is reset
with ``seed + e``, so all policies face the same drawn scenarios. The outputs (episodes.csv,
summary.csv, results.md, boxplot.png, config.yaml, command.txt): `evaluate`; ``--resume`` and
``--reuse`` keep completed episodes (docs/training.md).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import shlex
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from supply_env.maths.threads import use_torch_friendly_threading
from supply_env.utils.files import (
    atomic_path,
    atomic_write_text,
    complete_lines,
    load_json_bounded,
    load_yaml_bounded,
    remove_temporaries,
    remove_tree,
)

from .benchmarl_policy import (
    benchmarl_checkpoint,
    benchmarl_digest,
    benchmarl_label,
    is_benchmarl_spec,
    load_benchmarl_policy,
)
from .config import (
    OBS_FEATURES,
    SUPPLY_SCENARIOS,
    ConfigError,
    EvalConfig,
    is_supply_scenario,
    parse,
    validate_eval,
)
from .envs import batched_unsupported, make_parallel_env, make_vector_env
from .model_files import learner_actions, load_model, sha256_file, stacked_call
from .rllib_policy import checkpoint_folder, is_rllib_spec, load_rllib_policy, rllib_digest, rllib_label

SCRIPTED = ("qp", "qp-hidden", "lloyd", "stationary", "random")
"""Names of the scripted policies."""

NAMED_MODELS = {
    "default": "paper1_ppo_scratch.zip",
    "scratch": "paper1_ppo_scratch.zip",
    "imitation": "paper1_ppo.zip",
    "scratch-paper2": "paper2_ppo_scratch.zip",
    "any-team": "mixed_ppo_set_residual.zip",
    "any-team-hidden": "mixed_ppo_set_residual_hidden.zip",
}
"""Policy names of committed models in training/models/: ``default`` (the best model of either
kind: PPO from scratch, whose held-out median final J is below imitation's), ``scratch`` (PPO
from scratch, no imitation) and ``imitation`` (DAgger imitation of Lloyd plus PPO
fine-tuning), all trained on paper1, ``scratch-paper2`` (PPO from scratch on paper2) and
``any-team`` (the residual set policy trained on the ``mixed`` family, any team size and
demand count with K = 2) and ``any-team-hidden`` (the same under the paper's Hidden Capacity
information model: it sees neither its neighbours' supplies nor cells of true capacities);
docs/training.md. ``default`` on ``mixed`` is ``any-team`` (the first listed)."""


def model_meta(name: str) -> dict[str, Any]:
    """The metadata (``<model>.json``) of a committed model (`NAMED_MODELS`)."""
    meta = default_model_path(name).with_suffix(".json")
    return json.loads(meta.read_text()) if meta.is_file() else {}


def scenario_model(scenario: str) -> str | None:
    """The committed model ``default`` stands for on ``scenario``: the one trained on it
    (``default`` itself on paper1), None if no committed model was."""
    for name in NAMED_MODELS:
        if model_meta(name).get("scenario") == scenario:
            return name
    return None


def scenario_policies(cfg: EvalConfig) -> EvalConfig:
    """``cfg`` with ``default`` in its policies replaced by the scenario's committed model
    (`scenario_model`), or left out with a one-line note when there is none."""
    if "default" not in cfg.policies:
        return cfg
    name = scenario_model(cfg.scenario)
    if name == "default":
        return cfg
    if name is not None:
        policies = [name if spec == "default" else spec for spec in cfg.policies]
    else:
        policies = [spec for spec in cfg.policies if spec != "default"]
        trained = sorted({model_meta(n).get("scenario", "?") for n in NAMED_MODELS})
        print(
            f"note: policy 'default' left out: no committed model was trained on {cfg.scenario!r} "
            f"(they were trained on {', '.join(trained)})",
            file=sys.stderr,
        )
        if not policies:
            raise ConfigError(
                f"EvalConfig.policies: no committed model was trained on {cfg.scenario!r} and no other policy is listed"
            )
    return dataclasses.replace(cfg, policies=policies)


def check_layout(entry: PolicyEntry, cfg: Any, field: str = "EvalConfig.policies") -> None:
    """A model (`resolve_policy`) reads the observation layout ``cfg.scenario`` gives it (with
    ``cfg.env_kwargs``), else a one-line error naming ``field``, the model and both layouts."""
    model = entry.model
    space = getattr(getattr(model, "model", None), "observation_space", None)  # SB3
    if space is None:
        space = getattr(getattr(model, "module", None), "observation_space", None)  # RLlib
    if entry.kind not in ("sb3", "rllib") or space is None or space.shape is None:
        return
    wanted = int(np.prod(space.shape))
    env = make_parallel_env(
        cfg.scenario, cfg.max_cycles, "team", entry.env_kwargs(cfg.env_kwargs), obs_features=entry.obs_features
    )
    try:
        given = int(np.prod(env.observation_space(env.possible_agents[0]).shape))
    finally:
        env.close()
    if given != wanted:
        trained_on = entry.model.meta.get("scenario", "?")
        name = (
            f"{entry.spec!r} ({model_path(entry.spec).name})" if entry.spec in NAMED_MODELS else repr(str(entry.spec))
        )
        raise ConfigError(
            f"{field}: model {name} reads {wanted} observation features per robot "
            f"(its layout on {trained_on!r}, obs_features {entry.obs_features!r}), but {cfg.scenario!r} gives "
            f"{given}; use a scenario with its layout"
        )


COST_INFO_KEYS = ("team_cost", "total_cost", "J")
"""Per-agent ``info`` keys searched (in order) for the team cost J."""


def parse_args(argv: list[str] | None = None) -> EvalConfig:
    """EvalConfig from the command line."""
    return validate_eval(
        parse(EvalConfig, argv, prog="supply-env evaluate", description=(__doc__ or "").split("\n\n")[0])
    )


def default_model_path(name: str = "default") -> Path:
    """Path of a committed model (`NAMED_MODELS`, package data of supply_env.training)."""
    return Path(str(resources.files("supply_env.training").joinpath("models", NAMED_MODELS[name])))


class ModelPolicy:
    """A saved SB3 PPO model acting for every robot with shared parameters.

    Observations are normalised with the saved ``VecNormalize`` statistics (frozen), exactly as
    in training; ``deterministic`` uses the Gaussian's mean action. Loading goes through
    `training.model_files.load_model`: a model file may run code when loaded (pickle) unless
    its metadata allows the array-only path; a file failing its recorded digest is refused.
    """

    def __init__(self, path: str | Path, deterministic: bool = True):
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"EvalConfig.policies: model file {str(path)!r} does not exist")
        self.path = path
        # digests checked; no unpickling where the metadata allows it (training/model_files.py)
        self.model, self.vecnorm, self.meta = load_model(path)
        self.deterministic = deterministic

    @classmethod
    def of_model(cls, model: Any, vecnorm: Any, deterministic: bool = True) -> ModelPolicy:
        """A model being trained (its current weights; ``vecnorm``: its VecNormalize or None,
        whose statistics are read, not updated), for the training runs' periodic evaluation."""
        policy = cls.__new__(cls)
        policy.path, policy.model, policy.vecnorm, policy.meta = None, model, vecnorm, {}
        policy.deterministic = deterministic
        return policy

    def act(self, x: np.ndarray) -> np.ndarray:
        """Actions for stacked observations (robots, D) float32."""
        return learner_actions(self.model, self.vecnorm, x, self.deterministic)

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return stacked_call(self.act, observations)

    def per_copy(self, observations: np.ndarray) -> np.ndarray:
        """Actions (E, N, 2) for the batched env's observations (E, N, D): one `act` call per
        copy on its (N, D) block, the array the per-episode harness passes (so the actions do
        not depend on how many episodes run together)."""
        return np.stack([self.act(np.asarray(block, dtype=np.float32)) for block in observations])


class _SampledRandomPolicy:
    """Uniform random actions from a seeded generator (for envs without supply_env.policies.scripted)."""

    def __init__(self, env: Any, seed: int):
        self.env = env
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = {}
        for agent in observations:
            space = self.env.action_space(agent)
            out[agent] = self.rng.uniform(space.low, space.high).astype(space.dtype)
        return out


def scripted_policy(name: str, env: Any, tau: float | None, batched: bool, seed: int = 0) -> Any:
    """Scripted policy ``name`` of `supply_env.policies.scripted` bound to a supply_env
    ParallelEnv, or (``batched``) its batched form bound to a vector env."""
    from supply_env.policies import scripted as p

    if batched:
        qp, lloyd, stationary = p.BatchedQPPolicy, p.BatchedLloydPolicy, p.BatchedStationaryPolicy
    else:
        qp, lloyd, stationary = p.QPPolicy, p.LloydPolicy, p.StationaryPolicy
    if name in ("qp", "qp-hidden"):
        return qp(env, hidden_capacity=name == "qp-hidden", tau=tau)
    if name == "lloyd":
        return lloyd(env, tau=tau)
    if name == "stationary":
        return stationary(env)
    if name == "random":
        return p.BatchedRandomPolicy(env, seeds=[0] * env.num_envs) if batched else p.RandomPolicy(env, seed=seed)
    raise ConfigError(f"EvalConfig.policies: unknown policy {name!r}")


def model_path(spec: str) -> Path:
    """The model file a policy name stands for ("default": the committed model)."""
    return default_model_path(spec) if spec in NAMED_MODELS else Path(spec)


def check_policies(cfg: EvalConfig) -> None:
    """Every name of ``cfg.policies`` is usable, checked before any episode runs."""
    valid = ", ".join((*NAMED_MODELS, *SCRIPTED))
    for spec in cfg.policies:
        if spec in SCRIPTED:
            if not is_supply_scenario(cfg.scenario) and spec != "random":
                raise ConfigError(
                    f"EvalConfig.policies: {spec!r} is only available for {SUPPLY_SCENARIOS}, not {cfg.scenario!r}"
                )
            continue
        if is_rllib_spec(spec):  # an RLlib run folder or checkpoint (rllib_policy.py)
            continue
        if is_benchmarl_spec(spec):  # benchmarl:<checkpoint.pt> (benchmarl_policy.py)
            benchmarl_checkpoint(spec)
            continue
        if spec not in NAMED_MODELS and Path(spec).suffix != ".zip":
            raise ConfigError(
                f"EvalConfig.policies: unknown policy {spec!r} (valid: {valid}, a model .zip file, or an RLlib "
                "run folder or checkpoint)"
            )
        if not model_path(spec).is_file():
            raise ConfigError(f"EvalConfig.policies: model file {str(model_path(spec))!r} does not exist")


def policy_labels(specs: list[str]) -> list[str]:
    """Table labels: the scripted name, or ``ppo:<file stem>`` for a model; models whose stems
    clash (``runs/a/model.zip``, ``runs/b/model.zip``) are labelled by as many parent folders
    as tell them apart (``ppo:a/model``, ``ppo:b/model``). The same policy twice is an error."""
    rllib: dict[str, Any] = {s: checkpoint_folder(s) for s in specs if s not in SCRIPTED and is_rllib_spec(s)}
    rllib |= {spec: benchmarl_checkpoint(spec) for spec in specs if is_benchmarl_spec(spec)}
    paths = {spec: model_path(spec).resolve() for spec in specs if spec not in SCRIPTED and spec not in rllib}
    paths |= {spec: Path(str(folder)).resolve() for spec, folder in rllib.items()}
    if len(set(specs)) != len(specs) or len(set(paths.values())) != len(paths):
        raise ConfigError(f"EvalConfig.policies: the same policy is listed twice in {specs!r}")
    # RLlib runs: rllib:<run folder>[/<checkpoint>], or the path given where two run folders share a name
    labels = {spec: benchmarl_label(spec) if is_benchmarl_spec(spec) else rllib_label(spec) for spec in rllib}
    clashing = {label for label in labels.values() if list(labels.values()).count(label) > 1}
    clash = {spec: spec if is_benchmarl_spec(spec) else f"rllib:{spec}" for spec in labels}
    labels = {spec: clash[spec] if label in clashing else label for spec, label in labels.items()}
    paths = {spec: path for spec, path in paths.items() if spec not in rllib}

    def tail(path: Path, depth: int) -> str:
        """The file stem under its ``depth`` innermost folders."""
        return "/".join([*path.parent.parts[len(path.parent.parts) - depth :], path.stem])

    for spec, path in paths.items():
        depth = 0
        while depth < len(path.parent.parts) and any(
            other != path and tail(other, depth) == tail(path, depth) for other in paths.values()
        ):
            depth += 1
        labels[spec] = f"ppo:{tail(path, depth)}"
    return [spec if spec in SCRIPTED else labels[spec] for spec in specs]


class BatchedPolicy:
    """A policy for the harness from a function on stacked observations.

    ``fn`` maps an ``(n_robots, obs_dim)`` float32 array (the live robots, in the env's
    ``agents`` order) to ``(n_robots, act_dim)`` actions; a torch module, a JAX function or a
    scikit-learn regressor's ``predict`` all fit after a one-line wrapper. ``reset(seed)``,
    if ``fn`` has it, is called at the start of every episode.
    """

    def __init__(self, fn: Callable[[np.ndarray], Any]):
        self.fn = fn

    def reset(self, seed: int) -> None:
        if hasattr(self.fn, "reset"):
            self.fn.reset(seed)

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return stacked_call(self.fn, observations)


@dataclass
class PolicyEntry:
    """What a policy spec stands for (`resolve_policy`): a scripted controller, an SB3 model, an
    RLlib module or a Python callable, and the env layout it acts on.

    :param kind: ``"scripted"``, ``"sb3"``, ``"rllib"`` or ``"callable"``.
    :param spec: the name (scripted) or the callable.
    :param model: the loaded model (`ModelPolicy`, ``rllib_policy.RLlibPolicy``), else None.
    :param obs_features: the observation features the policy was trained with.
    :param trained_kwargs: the env keywords a saved model was trained with (its metadata),
        under the evaluation's own (`env_kwargs`); None: the evaluation's alone.
    """

    kind: str
    spec: Any = None
    model: Any = None
    obs_features: str = "none"
    trained_kwargs: dict[str, Any] | None = None

    def env_kwargs(self, env_kwargs: dict[str, Any]) -> dict[str, Any]:
        """The env keywords of its episodes, given the evaluation's ``env_kwargs``."""
        if self.trained_kwargs is None:
            return dict(env_kwargs)
        trained = {k: v for k, v in self.trained_kwargs.items() if k not in EVAL_ONLY_KWARGS}
        return {**trained, **env_kwargs}

    def per_env(self, env: Any, scenario: str, seed: int, tau: float | None) -> Any:
        """The policy on one ParallelEnv: observations dict -> actions dict (``tau``: the
        scripted controllers' quadrature accuracy, None: the env's)."""
        if self.kind == "scripted" and not is_supply_scenario(scenario):
            if self.spec == "random":
                return _SampledRandomPolicy(env, seed)
            raise ConfigError(
                f"EvalConfig.policies: {self.spec!r} is only available for {SUPPLY_SCENARIOS}, not {scenario!r}"
            )
        if self.kind == "scripted":
            tau = getattr(env.unwrapped, "tau", None) if tau is None else tau
            return scripted_policy(self.spec, env, tau, batched=False, seed=seed)
        return self.spec if self.kind == "callable" else self.model

    def batchable(self) -> bool:
        """It has a `per_copy` form: scripted controllers and SB3 models of a known layout
        (RLlib modules and Python callables act one env at a time)."""
        return self.kind in ("scripted", "benchmarl") or (self.kind == "sb3" and self.obs_features in OBS_FEATURES)

    def per_copy(self, venv: Any, tau: float | None) -> Any:
        """The policy on the copies of a vector env: (E, N, D) -> (E, N, 2), each copy's
        actions those `per_env` gives its ParallelEnv (`batchable` policies only)."""
        if self.kind == "scripted":
            return scripted_policy(self.spec, venv, venv.tau if tau is None else tau, batched=True)
        if not self.batchable():
            raise ValueError(f"a {self.kind} policy acts one env at a time")
        return self.model.per_copy


def resolve_policy(spec: Any, deterministic: bool = True) -> PolicyEntry:
    """The `PolicyEntry` of a ``--policies`` entry: a scripted name (`SCRIPTED`), a committed
    model's name (`NAMED_MODELS`) or a model ``.zip``, an RLlib run folder or checkpoint, or a
    Python callable (a `PolicyEntry` is returned as it is). Models are loaded here, once."""
    if isinstance(spec, PolicyEntry):
        return spec
    if callable(spec):
        return PolicyEntry("callable", spec)
    if spec in SCRIPTED:
        return PolicyEntry("scripted", spec)
    if is_benchmarl_spec(spec):
        return PolicyEntry("benchmarl", spec, load_benchmarl_policy(spec, deterministic))
    if is_rllib_spec(spec):
        model: Any = load_rllib_policy(spec, deterministic=deterministic)
        kind = "rllib"
    else:
        model = ModelPolicy(model_path(spec), deterministic=deterministic)
        kind = "sb3"
    # models saved before obs_features have the env's own layout
    features = model.meta.get("obs_features", "none")
    return PolicyEntry(kind, spec, model, features, dict(model.meta.get("env_kwargs", {})))


def team_cost(infos: dict[str, dict], rewards: dict[str, float] | None = None) -> float:
    """Team cost J from the per-agent infos (every robot reports the same J).

    Envs without a cost in ``info`` (the MPE2 plumbing check) fall back to minus the mean
    reward of the step (NaN at reset, where there is no reward)."""
    for info in infos.values():
        for key in COST_INFO_KEYS:
            if key in info:
                return float(info[key])
    if rewards:
        return -float(np.mean(list(rewards.values())))
    return float("nan")


def episode_row(seed: int, team_size: int, costs: list[float]) -> dict[str, Any]:
    """One episode's row from its team cost after reset and after every step."""
    trace = np.array(costs, dtype=np.float64)
    return {
        "seed": seed,
        "num_robots": int(team_size),
        "steps": len(costs) - 1,
        "J_initial": float(trace[0]),
        "J_final": float(trace[-1]),
        "J_mean": float(np.nanmean(trace)) if np.isfinite(trace).any() else float("nan"),
    }


def run_episode(env: Any, policy: Any, seed: int, on_step: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Roll ``policy`` out for one episode of a ParallelEnv reset with ``seed``: its `episode_row`
    (``on_step(1)`` after every step)."""
    observations, infos = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(seed)  # scripted randomness (RandomPolicy) drawn from the episode's seed
    team_size = sum(bool(infos.get(a, {}).get("present", True)) for a in env.agents)  # fixed roster: absent ones
    costs = [team_cost(infos)]
    while env.agents:
        actions = policy(observations)
        observations, rewards, _, _, infos = env.step(actions)
        costs.append(team_cost(infos, rewards))
        if on_step is not None:
            on_step(1)
    return episode_row(seed, team_size, costs)


def run_batched_episodes(
    make_venv: Callable[[int], Any],
    make_policy: Callable[[Any], Any],
    seeds: Sequence[int],
    num_envs: int,
    on_chunk: Callable[[list[dict[str, Any]]], None] | None = None,
    on_step: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:
    """One episode per seed as copies of one vector env (``make_venv(E)``), ``num_envs`` at a
    time, acted on by ``make_policy(venv)`` ((E, N, D) -> (E, N, 2), with an optional
    ``reset(seeds)``); rows as `run_episode` makes them, the same numbers (copy k is the
    ParallelEnv reset with its seed, bit for bit). ``on_chunk`` gets the rows of every finished
    group, ``on_step(n)`` is called after every step with the episodes it advanced."""
    rows: list[dict[str, Any]] = []
    venv = policy = None
    for start in range(0, len(seeds), num_envs):
        chunk = [int(s) for s in seeds[start : start + num_envs]]
        if venv is None or venv.num_envs != len(chunk):
            if venv is not None:
                venv.close()
            venv = make_venv(len(chunk))
            policy = make_policy(venv)
        assert policy is not None
        found = _run_chunk(venv, policy, chunk, on_step)
        rows.extend(found)
        if on_chunk is not None:
            on_chunk(found)
    if venv is not None:
        venv.close()
    return rows


def _run_chunk(
    venv: Any, policy: Any, seeds: list[int], on_step: Callable[[int], None] | None = None
) -> list[dict[str, Any]]:
    """The episodes of ``seeds`` as copies of ``venv`` (one copy per seed)."""
    observations, info = venv.reset(seed=seeds)
    if hasattr(policy, "reset"):
        policy.reset(seeds)
    count = len(seeds)
    team_size = info["present"].sum(axis=1)
    costs: list[list[float]] = [[float(j)] for j in info["team_cost"]]
    running = np.ones(count, dtype=bool)
    while np.any(running):
        actions = policy(observations)
        observations, _, _, _, info = venv.step(actions)
        ended = np.asarray(info.get("_final_obs", np.zeros(count, dtype=bool)))
        # the ended episode's last J (the copy is already reset), else the current one
        team = (
            np.where(ended, info["final_info"]["team_cost"], info["team_cost"]) if np.any(ended) else info["team_cost"]
        )
        for e in np.flatnonzero(running):
            costs[e].append(float(team[e]))
        if on_step is not None:
            on_step(int(running.sum()))
        running &= ~ended
    return [episode_row(seed, team_size[e], costs[e]) for e, seed in enumerate(seeds)]


def run_episodes(
    entry: PolicyEntry,
    scenario: str,
    max_cycles: int,
    env_kwargs: dict[str, Any],
    seeds: Sequence[int],
    num_envs: int,
    tau: float | None = None,
    on_rows: Callable[[list[dict[str, Any]]], None] | None = None,
    env_cache: dict[str, Any] | None = None,
    on_step: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:
    """The episodes of ``seeds`` for one policy, as `supply-env evaluate` and the training runs'
    periodic evaluations run them: as copies of one vector env (``num_envs`` at a time) where
    the policy and the env allow it (`PolicyEntry.per_copy`, `envs.batched_unsupported`), else
    one ParallelEnv episode after the other (kept in ``env_cache["env"]`` if given). Both give
    the same rows. ``on_rows`` is called with the rows of every finished group of episodes,
    ``on_step(n)`` after every step with the number of episodes it advanced."""
    kwargs = entry.env_kwargs(env_kwargs)
    features = entry.obs_features
    if entry.kind in ("sb3", "rllib") and entry.spec is not None:
        trained_on = entry.model.meta.get("scenario", scenario)
        if trained_on != scenario:
            print(f"note: {entry.spec} was trained on {trained_on!r}, evaluated on {scenario!r}", file=sys.stderr)
    if seeds and entry.batchable() and batched_unsupported(scenario, kwargs) is None:
        return run_batched_episodes(
            lambda count: make_vector_env(scenario, count, max_cycles, kwargs, features),
            lambda venv: entry.per_copy(venv, tau),
            seeds,
            num_envs,
            on_chunk=on_rows,
            on_step=on_step,
        )
    cache = {} if env_cache is None else env_cache
    if "env" not in cache:
        cache["env"] = make_parallel_env(scenario, max_cycles, "team", kwargs, obs_features=features)
    policy = entry.per_env(cache["env"], scenario, seeds[0] if seeds else 0, tau) if seeds else None
    rows = []
    for seed in seeds:
        rows.append(run_episode(cache["env"], policy, seed, on_step))
        if on_rows is not None:
            on_rows(rows[-1:])
    if env_cache is None:
        cache["env"].close()
    return rows


EVAL_ONLY_KWARGS = ("tau",)
"""Env keywords the evaluation sets, not the model (they do not change the observation layout):
J is reported at the evaluation's quadrature accuracy for every policy alike."""


def make_policy(spec: Any, cfg: EvalConfig) -> tuple[Any, Any]:
    """(policy, ParallelEnv) of a policy spec for one episode after the other (`resolve_policy`)."""
    entry = resolve_policy(spec, cfg.deterministic)
    env = make_parallel_env(
        cfg.scenario, cfg.max_cycles, "team", entry.env_kwargs(cfg.env_kwargs), obs_features=entry.obs_features
    )
    return entry.per_env(env, cfg.scenario, cfg.seed, cfg.controller_tau), env


def evaluate_policy(
    spec: Any,
    cfg: EvalConfig,
    progress: Any = None,
    on_episode: Any = None,
    label: str | None = None,
    done: dict[int, dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """All ``cfg.episodes`` episodes of one policy (`run_episodes`; ``on_episode(row)`` is called
    after each episode run here; episodes in ``done`` (by index) are taken as they are).
    ``progress`` (a tqdm bar over ``cfg.episodes * cfg.max_cycles`` episode-steps) advances by
    one for every step of every episode, so it moves while a group of batched episodes runs."""
    label = label or policy_labels([spec])[0]
    done = done or {}
    todo = [e for e in range(cfg.episodes) if e not in done]
    found: dict[int, dict[str, Any]] = {}

    def finished(rows: list[dict[str, Any]]) -> None:
        for row in rows:
            episode = row["seed"] - cfg.seed
            found[episode] = {"policy": label, "episode": episode, **row}
            if on_episode is not None:
                on_episode(found[episode])
            if progress is not None and row["steps"] < cfg.max_cycles:
                progress.update(cfg.max_cycles - row["steps"])  # ended early: its remaining steps

    if todo:
        entry = resolve_policy(spec, cfg.deterministic)
        seeds = [cfg.seed + e for e in todo]
        run_episodes(
            entry,
            cfg.scenario,
            cfg.max_cycles,
            cfg.env_kwargs,
            seeds,
            cfg.num_envs,
            cfg.controller_tau,
            finished,
            on_step=None if progress is None else progress.update,
        )
    return [done[e] if e in done else found[e] for e in range(cfg.episodes)]


def paired_win_rate(final: np.ndarray, other: np.ndarray) -> float:
    """Fraction of episodes whose final J is below ``other``'s on the same episode, ties 1/2."""
    return float(np.mean(np.where(final < other, 1.0, np.where(final == other, 0.5, 0.0))))


def summarise(rows: list[dict[str, Any]], labels: list[str]) -> tuple[list[dict[str, Any]], str]:
    """Per-policy statistics, and the name of the reference policy of the win rates."""
    reference = "qp" if "qp" in labels else labels[0]
    by = {label: sorted((r for r in rows if r["policy"] == label), key=lambda r: r["episode"]) for label in labels}
    ref_final = np.array([r["J_final"] for r in by[reference]])
    summary = []
    for label in labels:
        final = np.array([r["J_final"] for r in by[label]])
        mean = np.array([r["J_mean"] for r in by[label]])
        q1, med, q3 = np.percentile(final, [25, 50, 75])
        summary.append(
            {
                "policy": label,
                "episodes": len(final),
                "final_J_median": med,
                "final_J_q1": q1,
                "final_J_q3": q3,
                "mean_J_median": float(np.median(mean)),
                f"win_rate_vs_{reference}": paired_win_rate(final, ref_final),
            }
        )
    return summary, reference


def markdown_table(summary: list[dict[str, Any]], reference: str, cfg: EvalConfig) -> str:
    """The summary as a Markdown table with its settings in a caption line."""
    lines = [
        f"{cfg.scenario}, {cfg.episodes} episodes (seeds {cfg.seed}..{cfg.seed + cfg.episodes - 1}), "
        f"{cfg.max_cycles} steps; J = team cost (eq. 9, true capacities)",
        "",
        f"| policy | final J median | final J Q1 | final J Q3 | mean J over episode (median) | win rate vs {reference} |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for s in summary:
        lines.append(
            f"| {s['policy']} | {s['final_J_median']:.4g} | {s['final_J_q1']:.4g} | {s['final_J_q3']:.4g} "
            f"| {s['mean_J_median']:.4g} | {s[f'win_rate_vs_{reference}']:.2f} |"
        )
    lines += [
        "",
        "Lower J is better. final J: the cost after the last step, median and quartiles (Q1, Q3) over "
        "the episodes; mean J: the cost averaged over an episode's steps, median over the episodes; "
        f"win rate vs {reference}: the fraction of episodes whose final J is below {reference}'s on the "
        f"same episode, ties counting 1/2 (so {reference} itself scores 0.50).",
    ]
    return "\n".join(lines) + "\n"


def box_plot(rows: list[dict[str, Any]], labels: list[str], out_png: Path, title: str) -> Path:
    """Box plot of the final J per policy (log scale, as the paper's Fig. 2)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = [[r["J_final"] for r in rows if r["policy"] == label] for label in labels]
    fig, ax = plt.subplots(figsize=(1.4 * len(labels) + 2, 4.2), constrained_layout=True)
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(labels) + 1), labels, rotation=20)
    if all(np.all(np.asarray(d) > 0) for d in data):
        ax.set_yscale("log")
    ax.set_ylabel("final team cost J")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return out_png


def check_same_episodes(rows: list[dict[str, Any]], labels: list[str]) -> None:
    """Warn if two policies did not start from the same scenario (initial J or team size differ)."""
    first = {r["episode"]: r for r in rows if r["policy"] == labels[0]}
    for r in rows:
        f = first[r["episode"]]
        same_size = r["num_robots"] == f["num_robots"]
        same_cost = np.isclose(r["J_initial"], f["J_initial"], rtol=1e-4, equal_nan=True)  # env accuracy
        if not (same_size and same_cost):
            print(
                f"warning: episode {r['episode']}: {r['policy']} started from a different state than "
                f"{labels[0]} (N {r['num_robots']} vs {f['num_robots']}, J0 {r['J_initial']:.6g} vs "
                f"{f['J_initial']:.6g})",
                file=sys.stderr,
            )


REUSE_KEYS = ("scenario", "max_cycles", "env_kwargs", "controller_tau", "deterministic")
"""Settings that must agree for an earlier evaluation's episodes to be reused. Rows are
matched by their reset seed (episode e of this evaluation is seed ``seed + e``), so parts of
longer, shorter, unfinished or offset evaluations combine."""

EPISODE_FIELDS = ("policy", "episode", "seed", "num_robots", "steps", "J_initial", "J_final", "J_mean")
"""Columns of episodes.csv (written episode by episode, so an interrupted evaluation keeps its rows)."""


def model_digests(cfg: EvalConfig) -> dict[str, str]:
    """label -> sha256 of the model file (an RLlib policy's module weights), for every model policy of ``cfg``."""
    digests = {}
    for spec, label in zip(cfg.policies, policy_labels(cfg.policies)):
        if is_benchmarl_spec(spec):
            digests[label] = benchmarl_digest(spec)
        elif spec not in SCRIPTED and is_rllib_spec(spec):
            digests[label] = rllib_digest(spec)
        elif spec not in SCRIPTED and model_path(spec).is_file():
            digests[label] = sha256_file(model_path(spec))
    return digests


def read_episodes(path: Path) -> list[dict[str, Any]]:
    """The complete rows of an episodes.csv (a row cut by a kill is dropped), typed."""
    lines = complete_lines(path)
    rows = []
    for row in csv.DictReader(lines):
        if None in row or any(v is None for v in row.values()):
            continue  # not a complete row
        typed: dict[str, Any] = {k: (v if k == "policy" else float(v)) for k, v in row.items()}
        for k in ("episode", "seed", "num_robots", "steps"):
            typed[k] = int(typed[k])
        rows.append(typed)
    return rows


def reusable_rows(cfg: EvalConfig, folders: list[Path] | None = None, strict: bool = False) -> dict[str, list[dict]]:
    """Episodes of earlier evaluation folders (default ``cfg.reuse``) whose settings match
    ``cfg``: scripted policies by name, models only if the model file's sha256 is the one
    recorded there (models.json); rows are matched by reset seed. A folder with other settings
    is skipped with a note, or is an error if ``strict`` (resuming)."""
    found: dict[str, dict[int, dict[str, Any]]] = {}
    digests = model_digests(cfg)
    labels = set(policy_labels(cfg.policies))
    for folder in map(Path, cfg.reuse if folders is None else folders):
        if not (folder / "config.yaml").is_file() or not (folder / "episodes.csv").is_file():
            if strict:
                continue  # killed before its first episode: nothing to reuse
            raise ConfigError(f"EvalConfig.reuse: {str(folder)!r} has no config.yaml + episodes.csv")
        old = load_yaml_bounded(folder / "config.yaml", what="evaluation config")
        mismatch = [k for k in REUSE_KEYS if old.get(k) != getattr(cfg, k)]
        if mismatch:
            if strict:
                raise ConfigError(
                    f"EvalConfig.resume: {str(folder)!r} was run with different {', '.join(mismatch)}; "
                    "use another --out-dir or --overwrite"
                )
            print(f"note: not reusing {folder} (different {', '.join(mismatch)})", file=sys.stderr)
            continue
        old_digests = (
            load_json_bounded(folder / "models.json", what="model digests")
            if (folder / "models.json").is_file()
            else {}
        )
        for row in read_episodes(folder / "episodes.csv"):
            label = row["policy"]
            same_model = label in digests and old_digests.get(label) == digests[label]
            episode = row["seed"] - cfg.seed
            if label in labels and (label in SCRIPTED or same_model) and 0 <= episode < cfg.episodes:
                found.setdefault(label, {})[episode] = row | {"episode": episode}
    return {label: [by_episode[e] for e in sorted(by_episode)] for label, by_episode in found.items()}


def staging_folder(out_dir: Path) -> Path:
    """Where an evaluation writes until it has finished: ``<out_dir>.partial``."""
    return out_dir.with_name(out_dir.name + ".partial")


DEFAULT_OUT = Path("runs/eval")
"""Parent of the default output folders (`with_out_dir`)."""


def _holds_results(folder: Path) -> bool:
    return folder.is_dir() and any(folder.iterdir())


def with_out_dir(cfg: EvalConfig) -> EvalConfig:
    """``cfg`` with its output folder set: ``cfg.out_dir`` if given, else ``runs/eval/<scenario>``
    or the first of ``<scenario>-2``, ``<scenario>-3``, ... that is free, so that repeated runs
    with the default do not collide. With ``--resume`` the default is the last of them that
    exists (the interrupted one), with ``--overwrite`` the first."""
    if cfg.out_dir is not None:
        return cfg
    stem = Path(cfg.scenario).stem
    candidates = (DEFAULT_OUT / (stem if k == 1 else f"{stem}-{k}") for k in range(1, 10_000))
    chosen, taken = DEFAULT_OUT / stem, []
    for folder in candidates:
        if not (_holds_results(folder) or staging_folder(folder).exists()):
            chosen = folder
            break
        taken.append(folder)
    if cfg.overwrite:
        chosen = DEFAULT_OUT / stem
    elif cfg.resume and taken:
        chosen = taken[-1]
    return dataclasses.replace(cfg, out_dir=str(chosen))


def check_output(cfg: EvalConfig) -> None:
    """Refuse to touch earlier results (a finished or an interrupted evaluation in ``out_dir``)
    without ``--overwrite`` or ``--resume``: before any model is loaded, so the refusal is
    immediate."""
    out_dir = Path(with_out_dir(cfg).out_dir or "")
    if staging_folder(out_dir).exists() and not (cfg.resume or cfg.overwrite):
        raise ConfigError(
            f"EvalConfig.out_dir: {str(staging_folder(out_dir))!r} holds an interrupted evaluation; add --resume "
            "to continue it or --overwrite to discard it"
        )
    if _holds_results(out_dir) and not (cfg.resume or cfg.overwrite):
        raise ConfigError(
            f"EvalConfig.out_dir: {str(out_dir)!r} already holds results; choose another --out-dir, or add "
            "--overwrite to replace them or --resume to complete them"
        )


def prepare_output(cfg: EvalConfig) -> tuple[Path, Path, list[Path]]:
    """(out_dir, staging folder, folders whose episodes a resume reuses), as `check_output` allows."""
    check_output(cfg)
    out_dir = Path(with_out_dir(cfg).out_dir or "")
    work = staging_folder(out_dir)
    has_results = _holds_results(out_dir)
    if work.exists() and not cfg.resume:
        remove_tree(work)  # --overwrite
    work.mkdir(parents=True, exist_ok=True)
    remove_temporaries(work)
    sources = [work] + ([out_dir] if has_results and cfg.resume else [])
    return out_dir, work, sources


def evaluate(
    cfg: EvalConfig, command: str = "", policies: Mapping[str, Callable[..., Any]] | None = None
) -> tuple[list[dict[str, Any]], str]:
    """Run every policy of ``cfg`` and write the outputs; return (summary, markdown table).

    ``policies`` adds Python callables (the harness): label -> a function from the dict of
    observations of the live robots to the dict of their actions (optionally with a
    ``reset(seed)`` method), evaluated on the same seeded episodes as ``cfg.policies`` and
    listed after them. See `BatchedPolicy` for functions on stacked arrays.

    Everything is written to ``<out_dir>.partial`` first (episodes.csv row by row, the rest
    atomically) and moved to ``out_dir`` when complete, so a failed or killed evaluation never
    leaves a folder that mixes old and new files.
    """
    custom = dict(policies or {})
    cfg = with_out_dir(scenario_policies(cfg))
    check_policies(cfg)
    # before any batched episode: a model (torch) may run after scripted policies have started
    # numba's threads, and numba's default OpenMP layer slows torch
    use_torch_friendly_threading()
    for label, fn in custom.items():
        if not callable(fn):
            raise TypeError(f"evaluate: policies[{label!r}] must be callable, got {type(fn).__name__}")
    labels = policy_labels(cfg.policies) + list(custom)
    if len(set(labels)) != len(labels):
        raise ConfigError(f"evaluate: duplicate policy label in {labels!r}")
    # every model loaded and checked against the scenario's layout before anything is written
    check_output(cfg)
    entries = [resolve_policy(spec, cfg.deterministic) for spec in cfg.policies]
    for entry in entries:
        check_layout(entry, cfg)
    note_fixed_episodes(cfg)
    out_dir, work, sources = prepare_output(cfg)
    try:
        with one_torch_thread():
            return _evaluate_into(cfg, command, custom, labels, entries, out_dir, work, sources)
    except BaseException:
        if not read_episodes(work / "episodes.csv"):
            remove_tree(work)  # nothing to resume: a retry starts afresh, not with "add --resume"
        raise


@contextmanager
def one_torch_thread() -> Iterator[None]:
    """torch on one intra-op thread while the policies run (if torch is loaded), then as before.

    A policy network's forward pass is far too small to gain from more, and with torch's
    default of one thread per core, evaluations side by side slow each other down more than
    twofold (docs/training.md, "Several evaluations at once", has the measurement)."""
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def note_fixed_episodes(cfg: EvalConfig) -> None:
    """One line when every episode starts from the same state (a scenario file with fixed start
    positions): the deterministic policies' episodes are then all the same."""
    from supply_env.problem.scenario_files import draws_positions, is_scenario_file, read_scenario_data

    if cfg.episodes > 1 and is_scenario_file(cfg.scenario) and not draws_positions(read_scenario_data(cfg.scenario)):
        print(
            f"note: {cfg.scenario} has fixed start positions, so all {cfg.episodes} episodes start from the same "
            "state and a deterministic policy repeats one episode (--episodes 1 gives the same table)",
            file=sys.stderr,
        )


def _evaluate_into(
    cfg: EvalConfig,
    command: str,
    custom: dict[str, Callable[..., Any]],
    labels: list[str],
    entries: list[PolicyEntry],
    out_dir: Path,
    work: Path,
    sources: list[Path],
) -> tuple[list[dict[str, Any]], str]:
    """`evaluate` once its policies are checked and its folders chosen."""

    # what a resume or --reuse provides (rows of the staging folder, then of out_dir)
    done: dict[str, dict[int, dict[str, Any]]] = {}
    for found in ([reusable_rows(cfg, sources, strict=True)] if cfg.resume else []) + [reusable_rows(cfg)]:
        for label, rows in found.items():
            for row in rows:
                done.setdefault(label, {}).setdefault(row["episode"], row)
    commands = [folder / "command.txt" for folder in sources if (folder / "command.txt").is_file()]
    previous = commands[0].read_text() if commands else ""
    atomic_write_text(work / "config.yaml", yaml.safe_dump(dataclasses.asdict(cfg), sort_keys=False))
    atomic_write_text(work / "command.txt", previous + f"{command or shlex.join(sys.argv)}\n")
    atomic_write_text(work / "models.json", json.dumps(model_digests(cfg), indent=2) + "\n")

    # the journal (episodes.csv of the staging folder): the reused rows, then one row per
    # episode as it finishes, so a kill loses at most the episode in progress
    journal = work / "episodes.csv"
    kept = [done[label][e] for label in labels if label not in custom for e in sorted(done.get(label, {}))]
    write_csv(journal, kept, list(EPISODE_FIELDS))
    rows: list[dict[str, Any]] = []
    with open(journal, "a", newline="") as fh:
        writer: csv.DictWriter[str] = csv.DictWriter(fh, fieldnames=list(EPISODE_FIELDS), lineterminator="\n")

        def write(row: dict[str, Any]) -> None:
            writer.writerow(row)
            fh.flush()

        for spec, label in zip([*entries, *custom.values()], labels):
            reused = {} if label in custom else done.get(label, {})
            if reused:
                print(f"note: reusing {len(reused)} of the {cfg.episodes} episodes of {label!r}", file=sys.stderr)
            progress = None
            if cfg.progress_bar:
                from tqdm.auto import tqdm

                progress = tqdm(
                    total=cfg.episodes * cfg.max_cycles,
                    initial=len(reused) * cfg.max_cycles,
                    desc=f"{label} ({cfg.episodes} episodes x {cfg.max_cycles} steps)",
                    unit="step",
                )
            rows.extend(evaluate_policy(spec, cfg, progress, on_episode=write, label=label, done=reused))
            if progress is not None:
                progress.close()
    check_same_episodes(rows, labels)
    summary, reference = summarise(rows, labels)

    # final files, atomically, then the staging folder replaces out_dir
    write_csv(work / "episodes.csv", rows, list(EPISODE_FIELDS))  # canonical order
    write_csv(work / "summary.csv", summary, list(summary[0]))
    table = markdown_table(summary, reference, cfg)
    atomic_write_text(work / "results.md", table)
    with atomic_path(work / "boxplot.png") as tmp:
        box_plot(
            rows,
            labels,
            tmp,
            f"{cfg.scenario}: final J over {cfg.episodes} seeded episodes ({cfg.max_cycles} steps)",
        )
    remove_tree(out_dir)
    os.replace(work, out_dir)
    return summary, table


def write_csv(path: Path, rows: list[dict[str, Any]], fields: list[str]) -> None:
    """A CSV file written atomically."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buffer.getvalue())


def main(argv: list[str] | None = None) -> int:
    """Console entry point (``supply-env evaluate ...``); returns the exit status."""
    cfg = with_out_dir(parse_args(argv))
    command = shlex.join(["supply-env", "evaluate", *(sys.argv[1:] if argv is None else argv)])
    _, table = evaluate(cfg, command=command)
    print(table)
    print(f"outputs: {cfg.out_dir}")
    return 0


if __name__ == "__main__":  # through the console script's error handling (one line, exit 2)
    from supply_env.cli import main as cli_main

    raise SystemExit(cli_main(["evaluate", *sys.argv[1:]]))
