"""supply_env as a BenchMARL task family (BenchMARL's custom-task API, ``benchmarl.environments``).

`SupplyEnvTask` is a `benchmarl.environments.Task` enum with one member per task, each with a
YAML config in this package's ``conf/`` folder (`TaskConfig` is its schema):

| task | scenario | what varies between episodes |
| --- | --- | --- |
| ``SupplyEnvTask.PAPER1`` | Table I scenario 1 | N = 5...15 robots, their capacities and places |
| ``SupplyEnvTask.PAPER2`` | Table I scenario 2 | M = 2...4 demand masses |
| ``SupplyEnvTask.DELIVERY`` | scenario 1 with delivery (docs/delivery.md) | as PAPER1; supply is used up |

Usage, as for BenchMARL's own tasks::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig
    from supply_env.benchmarl import SupplyEnvTask

    task = SupplyEnvTask.PAPER1.get_from_yaml()  # or .get_task({...}) with `TaskConfig`'s fields
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
               model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
               seed=0, config=ExperimentConfig.get_from_yaml()).run()

Each task is built on the batched env (`supply_env.envs.torchrl.SupplyCoverageTorchRLEnv` over a
`SupplyCoverageVectorEnv`): BenchMARL's ``num_envs`` copies are one env of batch size
(num_envs,), stepped by one call, so BenchMARL uses it as a vectorised env (as VMAS) and wraps
no `SerialEnv` around it. One group, ``"robot"``, holds the fixed roster of the scenario's
largest team (15 slots on scenario 1): absent slots have presence flag 0 (the observation's last
entry), reward 0 and ignored actions; ``("robot", "mask")`` (the presence mask) and
``("robot", "cost")`` (J_i, eq. 9) travel in the collected data as the task's info
(`SupplyEnvClass.info_spec`), and the model sees only ``("robot", "observation")``. BenchMARL's
mean reward over a group's agents therefore counts absent slots as 0. Done is one flag per
copy (``"done"``, ``"terminated"``, ``"truncated"``), which BenchMARL's algorithms expand to the
group; an episode is truncated after ``max_steps`` steps, the evaluation rollouts' length.

`BenchMARLPolicy` loads a trained experiment's checkpoint as a policy for
`supply_env.training.evaluate.run_episodes` (and ``supply-env evaluate`` as
``benchmarl:<checkpoint.pt>``). A checkpoint is unpickled (BenchMARL's ``config.pkl`` and
``torch.load``): load only checkpoints you trust.

Needs the ``benchmarl`` extra (``pip install -c constraints/benchmarl.txt -e ".[benchmarl]"``);
``import supply_env`` never imports this module.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

try:
    import torch
    from benchmarl.environments.common import Task, TaskClass  # pyright: ignore[reportMissingImports]
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Composite
    from torchrl.envs import EnvBase
except ImportError as exc:  # the optional dependency: say which extra provides it
    raise ImportError(
        f"supply_env.benchmarl needs BenchMARL ({exc}); install the benchmarl extra: "
        'pip install -c constraints/benchmarl.txt "supply_env[benchmarl]"'
    ) from exc

import numpy as np
import yaml

from supply_env.envs.torchrl import GROUP, SupplyCoverageTorchRLEnv
from supply_env.envs.vector import vector_env
from supply_env.utils.flags import ConfigError

__all__ = ["CONF_DIR", "BenchMARLPolicy", "SupplyEnvClass", "SupplyEnvTask", "TaskConfig"]

CONF_DIR = Path(__file__).parent / "conf"
"""The tasks' YAML configs: ``conf/<task name, lower case>.yaml``."""

INFO_KEYS = ("mask", "cost")
"""The group's entries that are not the model's input (the presence mask, J_i)."""


@dataclasses.dataclass
class TaskConfig:
    """A supply_env task's config (its YAML file's keys); the fields are `supply_env.vector_env`'s.

    Attributes:
        scenario: ``"paper1"``, ``"paper2"`` (Table I) or a scenario file's path.
        max_steps: steps per episode (the env's ``max_cycles``; BenchMARL's evaluation rollouts).
        reward: the env's reward mode (``"individual"``, ``"team"`` or a local ratio in [0, 1]).
        reward_transform: ``"none"`` (-B_i) or ``"log1p"`` (-log(1 + B_i)), `supply_env.envs.rewards`.
        tau: the env's quadrature accuracy (None: the env's default).
        delivery: None (static supply) or the delivery variant's fields (``{}``: its defaults).
    """

    scenario: str = "paper1"
    max_steps: int = 500
    reward: Any = "individual"
    reward_transform: str = "log1p"
    tau: float | None = None
    delivery: dict[str, Any] | None = None

    def env_kwargs(self) -> dict[str, Any]:
        """The keywords of `supply_env.vector_env` (but ``scenario`` and ``num_envs``) it stands for."""
        kwargs: dict[str, Any] = {
            "max_cycles": self.max_steps,
            "reward": self.reward,
            "reward_transform": self.reward_transform,
        }
        if self.tau is not None:
            kwargs["tau"] = float(self.tau)
        if self.delivery is not None:
            kwargs["delivery"] = dict(self.delivery) if self.delivery else True
        return kwargs


def task_config(config: dict[str, Any] | None, where: str) -> TaskConfig:
    """`TaskConfig` of a task's config dict, else a one-line `ConfigError` naming the key."""
    config = dict(config or {})
    names = {f.name for f in dataclasses.fields(TaskConfig)}
    unknown = sorted(set(config) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} (valid: {', '.join(sorted(names))})")
    return TaskConfig(**config)


class SupplyEnvClass(TaskClass):
    """The BenchMARL `TaskClass` of every supply_env task (see the module docstring)."""

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Callable[[], EnvBase]:
        """A function making one `SupplyCoverageTorchRLEnv` of ``num_envs`` copies (copy e's
        first episode drawn with ``seed + e``); the actions are continuous only."""
        if not continuous_actions:
            raise ConfigError(f"{self.name}: supply_env's actions are continuous, not discrete")
        if str(device) != "cpu":
            raise ConfigError(f"{self.name}: supply_env's env runs on the CPU, not on device {device!r}")
        config = task_config(copy.deepcopy(self.config), self.name)
        kwargs = config.env_kwargs()

        def make() -> EnvBase:
            env = SupplyCoverageTorchRLEnv(vector_env(config.scenario, num_envs, **kwargs))
            if seed is not None:
                env.set_seed(seed)
            return env

        return make

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(task_config(self.config, self.name).max_steps)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        """One group, ``"robot"``, of the roster's slots ``robot_0`` ... ``robot_<N-1>``."""
        return {GROUP: [f"{GROUP}_{i}" for i in range(_env(env).num_agents)]}

    def observation_spec(self, env: EnvBase) -> Composite:
        """``("robot", "observation")``: the model's input (N, D), presence flag last."""
        spec = env.full_observation_spec_unbatched.clone()
        for key in INFO_KEYS:
            del spec[(GROUP, key)]
        del spec["team_cost"]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        """``("robot", "mask")`` (presence) and ``("robot", "cost")`` (J_i), kept in the data."""
        spec = env.full_observation_spec_unbatched.clone()
        del spec[(GROUP, "observation")]
        del spec["team_cost"]
        return spec

    def state_spec(self, env: EnvBase) -> Composite | None:
        return None  # critics that need a state (MAPPO's, MASAC's) concatenate the observations

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None  # every action is allowed; an absent slot's action is not read

    @staticmethod
    def env_name() -> str:
        return "supply_env"

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        """The team cost J (eq. 9) at the episodes' last steps in a collected batch, logged as
        ``collection/info/team_cost_final`` (median over the episodes that ended)."""
        done = batch.get(("next", "done")).reshape(-1)
        if not bool(done.any()):
            return {}
        cost = batch.get(("next", "team_cost")).reshape(-1)[done]
        return {"info/team_cost_final": float(cost.median())}


def _env(env: EnvBase) -> SupplyCoverageTorchRLEnv:
    """The `SupplyCoverageTorchRLEnv` under BenchMARL's transforms."""
    base = getattr(env, "base_env", env)
    if not isinstance(base, SupplyCoverageTorchRLEnv):
        raise TypeError(f"expected a SupplyCoverageTorchRLEnv, got {type(base).__name__}")
    return base


class SupplyEnvTask(Task):
    """supply_env's BenchMARL tasks; ``get_from_yaml()`` reads ``conf/<name>.yaml`` (`CONF_DIR`)."""

    PAPER1 = None
    PAPER2 = None
    DELIVERY = None

    @staticmethod
    def associated_class() -> type[TaskClass]:
        return SupplyEnvClass

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        """The task with the config of ``path`` (default: this package's ``conf/<name>.yaml``)."""
        file = Path(path) if path is not None else CONF_DIR / f"{self.name.lower()}.yaml"
        with open(file, encoding="utf-8") as handle:
            config = yaml.safe_load(handle) or {}
        if not isinstance(config, dict):
            raise ConfigError(f"{file}: a task config is a mapping, got {type(config).__name__}")
        return self.get_task(config=dataclasses.asdict(task_config(config, str(file))))


class BenchMARLPolicy:
    """A trained BenchMARL experiment's policy acting for every robot of a ParallelEnv (fixed
    roster) or of the copies of a vector env.

    Args:
        checkpoint: a checkpoint ``.pt`` of the experiment (``<folder>/checkpoints/checkpoint_<n>.pt``,
            with BenchMARL's ``config.pkl`` in ``<folder>``); unpickled, so only one you trust.
        deterministic: act with the policy's mode (BenchMARL's deterministic evaluation), else sample.
    """

    def __init__(self, checkpoint: str | Path, deterministic: bool = True) -> None:
        from benchmarl.experiment import Experiment  # pyright: ignore[reportMissingImports]

        checkpoint = Path(checkpoint)
        if not checkpoint.is_file():
            raise ConfigError(f"BenchMARLPolicy.checkpoint: {str(checkpoint)!r} is not a file")
        if not (checkpoint.parent.parent / "config.pkl").is_file():
            raise ConfigError(
                f"BenchMARLPolicy.checkpoint: no config.pkl two folders above {str(checkpoint)!r} "
                "(a BenchMARL checkpoint is <experiment folder>/checkpoints/checkpoint_<n>.pt)"
            )
        experiment = Experiment.reload_from_file(str(checkpoint))
        if not isinstance(experiment.task, SupplyEnvClass):
            raise ConfigError(f"BenchMARLPolicy.checkpoint: {str(checkpoint)!r} is not a supply_env task")
        self.path = checkpoint
        self.policy = experiment.policy
        self.deterministic = deterministic
        self.num_agents = len(experiment.group_map[GROUP])
        config = task_config(experiment.task.config, str(checkpoint))
        self.meta: dict[str, Any] = {
            "scenario": config.scenario,
            "env_kwargs": config.env_kwargs(),
            "algorithm": experiment.algorithm_name,
            "seed": experiment.seed,
        }
        experiment.close()

    def per_copy(self, observations: np.ndarray) -> np.ndarray:
        """(E, N, D) observations -> (E, N, 2) actions in [-1, 1] (float64)."""
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        x = torch.as_tensor(np.asarray(observations, dtype=np.float32))
        if x.ndim != 3 or x.shape[1] != self.num_agents:
            raise ValueError(f"observations must be (E, {self.num_agents}, D), got {tuple(x.shape)}")
        e, n = x.shape[:2]
        data = TensorDict({GROUP: TensorDict({"observation": x}, batch_size=(e, n))}, batch_size=(e,))
        mode = ExplorationType.DETERMINISTIC if self.deterministic else ExplorationType.RANDOM
        with torch.no_grad(), set_exploration_type(mode):
            actions = self.policy(data).get((GROUP, "action"))
        return actions.numpy().astype(np.float64)

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One ParallelEnv step: agent -> observation in, agent -> action out (fixed roster)."""
        agents = list(observations)
        if not agents:
            return {}
        x = np.stack([np.asarray(observations[a], dtype=np.float32) for a in agents])[None]
        actions = self.per_copy(x)[0].astype(np.float32)
        return dict(zip(agents, actions))
