"""Typed configuration for training and evaluation: dataclasses, YAML hyperparameters, CLI.

Resolution (lowest to highest precedence, as in RL Baselines3 Zoo): the dataclass defaults, the
scenario's entry of ``training/hyperparams/ppo.yml`` (or ``--hyperparams PATH``), the command
line's flags, parsed by tyro (`supply_env.utils.flags`; YAML values by the same parser, plain
data only). Every value is type- and range-checked; an error names the field and the value.
The resolved configuration and the command line are saved in every run folder.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import numpy as np

from supply_env.problem.scenario_files import is_scenario_file, load_scenario
from supply_env.problem.sources import HELD_OUT_NAMES, SCENARIO_NAMES
from supply_env.utils.files import InputLimitError, loads_yaml_bounded, read_text_bounded
from supply_env.utils.flags import ConfigError, Flag, JsonDict, optional_value
from supply_env.utils.flags import parse as parse_flags

SUPPLY_SCENARIOS = SCENARIO_NAMES + HELD_OUT_NAMES
"""Named scenarios of ``supply_env.parallel_env``."""

TEST_SCENARIOS = ("mpe2_simple_spread",)
"""PettingZoo's MPE2 ``simple_spread_v3`` (N = 3, continuous), to check the plumbing only."""


def is_supply_scenario(scenario: str) -> bool:
    """A scenario ``supply_env.parallel_env`` takes: a name of `SUPPLY_SCENARIOS` or the path of a
    scenario file (.yaml, .yml, .json; docs/scenario_files.md)."""
    return scenario in SUPPLY_SCENARIOS or is_scenario_file(scenario)


REWARDS = ("team", "individual")
"""Reward modes of ``supply_env.parallel_env`` accepted by the training script."""

TRAINING_REWARDS = ("neighbourhood", "difference")
"""Reward costs computed by the training wrappers (training/shaping.py), not the env."""

RESIDUAL_GAIN_BINS_MAX = 1000
"""Largest TrainConfig.residual_gain_bins (and a model file's ``gain_bins``): a bound on the input."""

RESIDUAL_GAIN_NOISE_MAX = 10.0
"""Largest TrainConfig.residual_gain_noise (and a model file's ``gain_noise``): a bound on the input."""

COST_TRANSFORMS = ("log", "log_delta", "none")
"""Values of TrainConfig.cost_transform (the one list; the wrappers that implement each name
check their own subset)."""

OBS_FEATURES = ("none", "centroid")
"""Values of TrainConfig.obs_features (training/shaping.py)."""

TRAINING_BACKENDS = ("sb3", "rllib")
"""Training libraries of ``supply-env train --backend`` (not the QP solvers of
`supply_env.control.controllers.BACKENDS`)."""


@dataclass
class TrainConfig:
    """PPO with parameter sharing on a PettingZoo ParallelEnv (every agent one SB3 sub-env)."""

    # --- environment ------------------------------------------------------------------------
    scenario: str = "paper1"
    """Environment: a supply_env scenario (paper1, paper2, mixed, mixed-wide (mixed with wider demands, some of one type only), mixed-papers (mixed, paper1 and paper2 episodes), hardware1, hardware2, or a scenario file .yaml/.json, docs/scenario_files.md) or mpe2_simple_spread (plumbing check)."""
    max_cycles: int = 500
    """Episode length in env steps (truncation, bootstrapped by PPO); the paper's horizon is 500 steps of dt = 0.1 s."""
    reward: str = "individual"
    """Cost behind each robot's reward: "individual" (J_i = sum_j J_i^j), "team" (J), "neighbourhood" (own plus Voronoi neighbours' cost, training/shaping.py), "difference" (the team cost against robot i alone standing still, training/shaping.py; with cost_transform log_delta), or a blend weight in [0, 1] of J_i (MPE local_ratio)."""
    cost_transform: str = "log"
    """Reward from that cost: "log" (-log(cost + log_eps), see envs.LogCostReward), "log_delta" (log(C_t + log_eps) - log(C_t+1 + log_eps), the one-step improvement; team or neighbourhood cost) or "none" (the env's reward as is)."""
    log_eps: float = 1e-5
    """Floor inside the log of cost_transform="log"."""
    env_kwargs: JsonDict = field(default_factory=dict)
    """Further keyword arguments of supply_env.parallel_env (JSON on the command line), e.g. {"reward_transform": "log"}."""
    obs_features: str = "none"
    """Features appended to each robot's observation (training/shaping.py): "none" (the env's layout) or "centroid"; saved in model.json so evaluation rebuilds the layout."""
    n_envs: int = 4
    """Environment copies; SB3 sees n_envs * len(possible_agents) sub-environments (padding included)."""
    vec_env: str = "auto"
    """SB3 adapter, decided by the env kind: "auto" (the one that runs), "batched" (supply_env scenarios: all copies in one supply_env.vector_env, training/vec_env.py) or "loop" (other PettingZoo envs, e.g. mpe2_simple_spread: n_envs ParallelEnvs stepped in sequence, training/pettingzoo_vec_env.py); naming the other one is an error."""

    # --- run ----------------------------------------------------------------------------------
    seed: int = 0
    """Seed of Python, NumPy and torch; env copy c is reset with seed + c (later resets continue its own stream)."""
    total_timesteps: int = 1_000_000
    """Agent-slot transitions to collect (SB3's count: padding slots of smaller teams included)."""
    out_dir: str = "runs"
    """Folder under which the run folder is created."""
    run_name: str | None = None
    """Run folder name; default <scenario>__ppo__<seed>__<UTC time>."""
    checkpoint_freq: int = 200_000
    """Save model + VecNormalize statistics every this many timesteps (0: only the final model)."""
    eval_freq: int = 150_000
    """Every this many timesteps, run the current deterministic policy on eval_episodes held-out episodes (0: never)."""
    eval_episodes: int = 4
    """Episodes of the periodic evaluation (the same seeded scenarios every time)."""
    eval_seed: int = 20_000
    """Periodic-evaluation episode e is reset with eval_seed + e (disjoint from training seeds and from evaluate's 10000+)."""
    resume: Annotated[str | None, optional_value("auto")] = None
    """Continue an interrupted run exactly: "auto" (also --resume alone; the run folder <out_dir>/<run_name>; a new run if it does not exist yet), a run folder, or one of its checkpoints/ppo_<t>.zip. The run keeps its config.yaml (only total_timesteps, progress_bar and verbose may change) and appends to its logs; "auto" and a folder pick the latest complete checkpoint."""
    overwrite: Flag = False
    """Delete an existing run folder of the same name and start again (without it, an existing folder is an error)."""
    progress_bar: Flag = True
    """Show a tqdm/rich progress bar."""
    tensorboard: Flag = True
    """Write TensorBoard event files into <run>/tb."""
    torch_threads: int = 1
    """torch.set_num_threads; 1 is fastest for small MLPs on a shared CPU."""
    verbose: int = 0
    """SB3 verbosity (1 prints the log table after every update)."""
    hyperparams: str | None = None
    """YAML file of hyperparameters keyed by scenario; default: the packaged training/hyperparams/ppo.yml."""

    # --- training library (training/rllib_backend.py; docs/ray.md) ----------------------------
    backend: str = "sb3"
    """Training library: "sb3" (Stable-Baselines3 in this process) or "rllib" (Ray RLlib PPO, sampling spread over Ray actors; needs the rllib extra)."""
    num_env_runners: int = 1
    """rllib: Ray actors that sample episodes, anywhere on the cluster (0: sample in this process)."""
    num_envs_per_env_runner: int = 1
    """rllib: env copies each env runner steps in sequence."""
    ray_address: str | None = None
    """rllib: address of a running Ray cluster to join (e.g. 10.0.0.5:6379, or "auto" on one of its nodes); None: start a local Ray instance."""

    # --- imitation warm start (training/imitation.py) -----------------------------------------
    bc_teacher: str | None = None
    """Scripted teacher for a DAgger warm start of the actor before PPO ("lloyd" or "qp"; None: PPO from scratch)."""
    bc_rounds: int = 3
    """DAgger rounds (round 0 rolls the teacher out, later rounds the learner with teacher labels)."""
    bc_episodes: int = 6
    """Episodes per DAgger round (seeded seed + 1000 + k, disjoint from training and evaluation seeds)."""
    bc_epochs: int = 30
    """Passes of the actor regression over all data after each round."""
    bc_learning_rate: float = 1e-3
    """Adam step size of the actor regression."""
    bc_log_std: float | None = -1.5
    """After the warm start, set the Gaussian's log std to this (exploration of the fine-tuning; None: keep)."""

    # --- second phase (training/train.py) ----------------------------------------------------
    init_from: str | None = None
    """A model .zip (with its .vecnormalize.pkl) whose policy weights and normalisation statistics a new run starts from: a second training phase of an earlier run (None: a fresh network)."""
    init_log_std: float | None = None
    """With init_from: set the Gaussian's log std to this before learning (None: keep the model's)."""

    # --- PPO ----------------------------------------------------------------------------------
    learning_rate: float = 3e-4
    """Adam step size (initial value when learning_rate_schedule is linear)."""
    learning_rate_schedule: str = "constant"
    """"constant" or "linear" (decays to 0 at total_timesteps)."""
    n_steps: int = 128
    """Rollout length per sub-environment between updates (buffer = n_steps * num sub-envs)."""
    batch_size: int = 1024
    """Minibatch size (of active transitions; padding is excluded)."""
    n_epochs: int = 10
    """Passes over each rollout."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO clipping parameter."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient."""
    vf_coef: float = 0.5
    """Value loss coefficient."""
    max_grad_norm: float = 0.5
    """Gradient clipping norm."""
    target_kl: float | None = None
    """Stop the epochs of an update early when the approximate KL exceeds this (None: never)."""
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    """Hidden layer widths, shared shape for the separate policy and value networks."""
    activation: str = "tanh"
    """Hidden activation: tanh, relu or elu."""
    policy_arch: str = "mlp"
    """Network: "mlp" (an MLP over the flat observation) or "set" (training/set_policy.py: per-token encoders and masked attention over the demand and neighbour slots, invariant to their order and padding, so one model serves any team size and demand count of the layout; net_arch are then its heads; needs a supply_env scenario, obs_features "none" and normalize_obs false, docs/training.md)."""
    set_centroid_gain: float | None = None
    """With policy_arch "set": also give each demand token tanh(gain x its centroid offset), the offset in units of the region's half-width (100: the paper's half-width 1 m over v_max dt = 0.01 m, so the channel reads the step to the centroid in units of a full-speed step); None: not (the layout of models saved before it)."""
    residual_lloyd: Flag = False
    """With policy_arch "set": the mean action is (1 + alpha) x the observation's Lloyd step + beta x its coupling step + a correction, the gains and the correction read out of the network from zero (training/residual_policy.py: residual RL, the untrained policy is Lloyd's controller, nothing is imitated); needs env_kwargs step_features true."""
    residual_gain_bins: int = 0
    """With residual_lloyd: 0, or the number >= 2 of hat functions of the episode's clock whose linear read-out is added to the gains (a learned schedule over the episode, training/residual_policy.py `clock_basis`; 0: the gains read the latent only, as any-team's first model)."""
    residual_gain_noise: float = 0.0
    """With residual_lloyd: 0, or the initial standard deviation of a noise on the gains as well as on the action (training/residual_policy.py `GainNoiseGaussian`: exploration along Lloyd's and the coupling step, in proportion to their length; learned, like log_std)."""
    log_std_init: float = 0.0
    """Initial log standard deviation of the Gaussian policy (actions are in [-1, 1])."""
    normalize_obs: Flag = True
    """Running mean/std normalisation of observations (MaskedVecNormalize; statistics saved beside the model)."""
    normalize_reward: Flag = True
    """Scale rewards by the running std of the discounted return (MaskedVecNormalize)."""
    device: str = "cpu"
    """torch device."""


@dataclass
class EvalConfig:
    """Evaluate learned and scripted policies on the same seeded episodes."""

    policies: list[str] = field(default_factory=lambda: ["default", "qp", "qp-hidden", "lloyd", "stationary", "random"])
    """Policies: a trained model .zip path, "default" (the committed model trained on the scenario: "scratch" on paper1, "scratch-paper2" on paper2; left out with a note on other scenarios), "scratch" (the committed PPO-from-scratch model), "imitation" (the committed imitation + PPO model), "scratch-paper2" (PPO from scratch on paper2), "any-team" (the residual set policy for any team of K = 2, trained on "mixed"), "any-team-hidden" (the same under hidden capacities), qp, qp-hidden, lloyd, random, stationary."""
    scenario: str = "paper1"
    """Scenario of every episode: paper1, paper2, mixed, mixed-wide (mixed with wider demands, some of one type only), mixed-papers (mixed, paper1 and paper2 episodes), a held-out variant of mixed (mixed-n64, mixed-n128, mixed-m6, mixed-triangle, mixed-irregular), hardware1, hardware2 or a scenario file .yaml/.json (docs/scenario_files.md); a model must have been trained on a scenario with the same observation layout."""
    episodes: int = 50
    """Number of episodes (one scenario draw each)."""
    seed: int = 10_000
    """Episode e is reset with seed + e; training uses seeds 0 .. n_envs - 1, so the default is disjoint from training."""
    max_cycles: int = 500
    """Episode length (the paper's horizon: 500 steps of dt = 0.1 s)."""
    env_kwargs: JsonDict = field(default_factory=dict)
    """Keyword arguments of supply_env.parallel_env for every policy; a model also keeps its training ones (its observation layout) except tau."""
    out_dir: str | None = None
    """Folder for the table (results.md, summary.csv), per-episode costs (episodes.csv) and box plot (boxplot.png); None: runs/eval/<scenario>, or the first of runs/eval/<scenario>-2, -3, ... that holds no results (--resume: the last one)."""
    controller_tau: float | None = None
    """Quadrature accuracy of the scripted controllers (qp, qp-hidden, lloyd); None = the env's own tau (its cost is within 1e-5 relative of an accurate evaluation)."""
    deterministic: Flag = True
    """Learned policies act with the mean action (no sampling)."""
    progress_bar: Flag = True
    """Show a progress bar over episodes."""
    resume: Flag = False
    """Continue an interrupted evaluation of out_dir with the same settings: its completed episodes are kept, the rest are run."""
    overwrite: Flag = False
    """Replace the results already in out_dir (without it, or resume, an out_dir holding results is an error)."""
    reuse: list[str] = field(default_factory=list)
    """Earlier evaluation folders whose scripted-policy episodes are reused when their config.yaml has the same scenario, seeds, episodes, max_cycles, env_kwargs and controller_tau."""
    num_envs: int = 16
    """Episodes of one policy stepped together as copies of one batched env (supply_env.vector_env; supply_env scenarios with the fixed roster, other envs run one episode at a time); the results do not depend on it, 1 steps one episode at a time."""


def _flag_tokens(name: str, value: Any, annotation: Any) -> list[str]:
    """The flags that give field ``name`` the YAML value ``value`` (so that the command line's
    parser reads and checks both alike: "3e-4", a string in YAML 1.1, is a float here too)."""
    if isinstance(value, (list, tuple)):
        return [f"--{name}", *(_flag_word(item) for item in value)]
    if isinstance(value, dict):
        return [f"--{name}={json.dumps(value)}"]
    if isinstance(value, float) and value.is_integer() and annotation is int:
        value = int(value)  # 1.0e+6: YAML's float for a count
    return [f"--{name}={_flag_word(value)}"]


def _flag_word(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def from_mapping(cls: type, values: dict[str, Any], source: str) -> dict[str, Any]:
    """Type-check a mapping of field overrides for ``cls`` (read from ``source``, a file);
    unknown keys are an error. Values are read as the command line's flags are."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    tokens: list[str] = []
    for key, value in values.items():
        if key not in names:
            raise ConfigError(f"{source}: unknown {cls.__name__} field {key!r} (known: {', '.join(sorted(names))})")
        if value is None and type(None) not in typing.get_args(hints[key]):
            raise ConfigError(f"{source}: {key} must not be None")
        tokens += _flag_tokens(key, value, hints[key])
    parsed = parse_flags(cls, tokens, prog=source, source=source)
    return {key: getattr(parsed, key) for key in values}


def load_hyperparams(scenario: str, path: str | None = None) -> dict[str, Any]:
    """The ``scenario`` entry of the hyperparameter YAML (plain data, merged over ``defaults``)."""
    if path is None:
        text = resources.files("supply_env.training").joinpath("hyperparams/ppo.yml").read_text()
        source = "training/hyperparams/ppo.yml"
    else:
        try:
            text = read_text_bounded(path, what="hyperparameter file")
        except InputLimitError as error:
            raise ConfigError(f"TrainConfig.hyperparams: {error}") from None
        except FileNotFoundError:
            raise ConfigError(f"TrainConfig.hyperparams: cannot read {path!r} (No such file or directory)") from None
        except OSError as error:
            raise ConfigError(f"TrainConfig.hyperparams: cannot read {path!r} ({error.strerror or error})") from None
        source = str(path)
    try:
        table = loads_yaml_bounded(text, source) or {}
    except InputLimitError as error:
        raise ConfigError(f"TrainConfig.hyperparams: {error}") from None
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: expected a mapping of scenario -> hyperparameters")
    entry = dict(table.get("defaults") or {})
    if scenario in table:
        entry.update(table[scenario] or {})
    return from_mapping(TrainConfig, entry, f"{source} [{scenario}]")


def check_field(cfg: Any, ok: bool, name: str, requirement: str) -> None:
    """A `ConfigError` naming ``cfg``'s field ``name``, its value and the ``requirement`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"{type(cfg).__name__}.{name} {requirement}, got {getattr(cfg, name)!r}")


def check_scenario(cfg: Any) -> None:
    """``cfg.scenario`` is a named scenario family, a test scenario, or a file that exists and
    holds a valid scenario (its error names the field)."""
    check_field(
        cfg,
        is_supply_scenario(cfg.scenario) or cfg.scenario in TEST_SCENARIOS,
        "scenario",
        f"must be one of {SUPPLY_SCENARIOS + TEST_SCENARIOS} or a scenario file (.yaml, .yml, .json)",
    )
    if is_scenario_file(cfg.scenario):
        try:
            load_scenario(cfg.scenario, rng=np.random.default_rng(0))
        except (OSError, ValueError, TypeError) as error:
            raise ConfigError(f"{type(cfg).__name__}.scenario: {error}") from error


def _is_weight(value: str) -> bool:
    try:
        return 0.0 <= float(value) <= 1.0
    except ValueError:
        return False


def reward_argument(reward: str) -> str | float:
    """TrainConfig.reward as `training.envs.make_parallel_env` expects it: a mode name or a float blend weight."""
    return reward if reward in REWARDS + TRAINING_REWARDS else float(reward)


_CHOICES = {
    "cost_transform": COST_TRANSFORMS,
    "obs_features": OBS_FEATURES,
    "vec_env": ("auto", "batched", "loop"),
    "activation": ("tanh", "relu", "elu"),
    "policy_arch": ("mlp", "set"),
    "learning_rate_schedule": ("constant", "linear"),
    "backend": TRAINING_BACKENDS,
    "bc_teacher": (None, "lloyd", "qp"),
}
"""TrainConfig fields that take one of a few values (their docstrings say what each means)."""

_COUNTS = ("max_cycles", "n_envs", "total_timesteps", "n_steps", "batch_size", "n_epochs", "torch_threads")
_COUNTS += ("bc_rounds", "bc_episodes", "bc_epochs", "eval_episodes", "num_envs_per_env_runner")
_POSITIVE = ("log_eps", "bc_learning_rate", "learning_rate", "clip_range")
_NONNEGATIVE = ("checkpoint_freq", "eval_freq", "num_env_runners", "ent_coef", "vf_coef", "max_grad_norm")


def validate_train(cfg: TrainConfig) -> TrainConfig:
    """Range checks for ``TrainConfig``; returns ``cfg``."""

    def check(ok: bool, name: str, requirement: str) -> None:
        check_field(cfg, ok, name, requirement)

    check_scenario(cfg)
    rewards = REWARDS + TRAINING_REWARDS
    check(cfg.reward in rewards or _is_weight(cfg.reward), "reward", f"must be one of {rewards} or a number in [0, 1]")
    for name, choices in _CHOICES.items():
        check(getattr(cfg, name) in choices, name, f"must be one of {choices}")
    reward, transform = cfg.reward, cfg.cost_transform
    check(
        reward not in TRAINING_REWARDS or transform in ("log", "log_delta"),
        "cost_transform",
        f"must be 'log' or 'log_delta' with reward {reward!r}",
    )
    check(
        reward != "difference" or transform == "log_delta",
        "cost_transform",
        "must be 'log_delta' with reward 'difference'",
    )
    check(
        transform != "log_delta" or reward in ("team", *TRAINING_REWARDS),
        "reward",
        "must be 'team', 'neighbourhood' or 'difference' with cost_transform 'log_delta'",
    )
    for name in _COUNTS:
        check(getattr(cfg, name) > 0, name, "must be a positive integer")
    for name in _POSITIVE:
        check(getattr(cfg, name) > 0, name, "must be > 0")
    for name in _NONNEGATIVE:
        check(getattr(cfg, name) >= 0, name, "must be >= 0")
    check(0 < cfg.gamma <= 1, "gamma", "must be in (0, 1]")
    check(0 <= cfg.gae_lambda <= 1, "gae_lambda", "must be in [0, 1]")
    check(cfg.target_kl is None or cfg.target_kl > 0, "target_kl", "must be > 0 or None")
    check(
        len(cfg.net_arch) > 0 and all(isinstance(w, int) and w > 0 for w in cfg.net_arch),
        "net_arch",
        "must be a non-empty list of positive integers",
    )
    check(
        cfg.obs_features == "none" or not cfg.env_kwargs.get("hidden_capacity"),
        "obs_features",
        "must be 'none' with env_kwargs hidden_capacity (the centroid feature reads the true-capacity cells)",
    )
    set_policy = cfg.policy_arch == "set"
    check(
        not set_policy or is_supply_scenario(cfg.scenario),
        "scenario",
        "must be a supply_env scenario with policy_arch 'set'",
    )
    check(not set_policy or cfg.obs_features == "none", "obs_features", "must be 'none' with policy_arch 'set'")
    check(
        not set_policy or not cfg.normalize_obs,
        "normalize_obs",
        "must be false with policy_arch 'set' (per-entry statistics differ from slot to slot; the set policy scales its inputs itself)",
    )
    gain = cfg.set_centroid_gain
    check(gain is None or set_policy, "set_centroid_gain", "needs policy_arch 'set'")
    check(
        gain is None or (isinstance(gain, (int, float)) and 0.0 < gain < float("inf")),
        "set_centroid_gain",
        "must be a positive number or None",
    )
    check(not cfg.residual_lloyd or set_policy, "residual_lloyd", "needs policy_arch 'set'")
    check(
        not cfg.residual_lloyd or cfg.env_kwargs.get("step_features") is True,
        "residual_lloyd",
        "needs env_kwargs step_features true (the policy reads Lloyd's step from the observation)",
    )
    bins = cfg.residual_gain_bins
    check(
        type(bins) is int and (bins == 0 or 2 <= bins <= RESIDUAL_GAIN_BINS_MAX),
        "residual_gain_bins",
        f"must be 0 or an int in [2, {RESIDUAL_GAIN_BINS_MAX}]",
    )
    check(bins == 0 or cfg.residual_lloyd, "residual_gain_bins", "needs residual_lloyd true")
    noise = cfg.residual_gain_noise
    check(
        isinstance(noise, (int, float)) and not isinstance(noise, bool) and 0.0 <= noise <= RESIDUAL_GAIN_NOISE_MAX,
        "residual_gain_noise",
        f"must be a number in [0, {RESIDUAL_GAIN_NOISE_MAX:g}]",
    )
    check(noise == 0 or cfg.residual_lloyd, "residual_gain_noise", "needs residual_lloyd true")
    resume = cfg.resume
    check(
        resume is None or resume == "auto" or Path(resume).is_dir() or Path(resume).suffix == ".zip",
        "resume",
        "must be 'auto', a run folder or a checkpoint .zip",
    )
    check(resume is None or resume == "auto" or Path(resume).exists(), "resume", "does not exist")
    check(not (resume and cfg.overwrite), "overwrite", "cannot be combined with resume")
    return cfg


def validate_eval(cfg: EvalConfig) -> EvalConfig:
    """Range checks for ``EvalConfig``; returns ``cfg``."""
    check_scenario(cfg)
    check_field(cfg, cfg.episodes > 0, "episodes", "must be a positive integer")
    check_field(cfg, cfg.max_cycles > 0, "max_cycles", "must be a positive integer")
    check_field(cfg, len(cfg.policies) > 0, "policies", "must name at least one policy")
    check_field(cfg, cfg.num_envs > 0, "num_envs", "must be a positive integer")
    check_field(cfg, not (cfg.resume and cfg.overwrite), "overwrite", "cannot be combined with resume")
    return cfg


def given_fields(cls: type, argv: Sequence[str]) -> list[str]:
    """The fields of ``cls`` that flags in ``argv`` set (``--n-envs 3``, ``--n_envs=3``)."""
    names = {f.name for f in dataclasses.fields(cls)}
    given = [arg[2:].split("=", 1)[0].replace("-", "_") for arg in argv if arg.startswith("--")]
    return list(dict.fromkeys(name for name in given if name in names))


def parse(
    cls: type,
    argv: Sequence[str] | None,
    prog: str,
    description: str,
    layers: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
) -> Any:
    """Parse ``argv`` into ``cls``: defaults < ``layers(flags given)`` < the flags given.

    ``layers`` receives the values of the flags that ``argv`` gives (the scenario picks its
    YAML entry, ``--resume`` the run's saved config) and returns field values that the flags
    then override; ``--help`` shows the layered values as the defaults. ``argv`` None:
    ``sys.argv[1:]``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    default = None
    if layers is not None:
        first = parse_flags(cls, [arg for arg in argv if arg not in ("-h", "--help")], prog=prog)
        default = cls(**layers({name: getattr(first, name) for name in given_fields(cls, argv)}))
    return parse_flags(cls, argv, prog=prog, description=description, default=default)
