"""The batched env as a native TorchRL environment (`torchrl.envs.EnvBase`), batch size (E,).

`SupplyCoverageTorchRLEnv` runs a `SupplyCoverageVectorEnv` of E copies behind TorchRL's
tensordict API, without TorchRL's PettingZoo conversion layer: one call steps every copy, and
the arrays go to tensors without a copy per robot. Its keys (one group ``"robot"``) and reset
convention: docs/vector_env.md "TorchRL". Copy e follows
``SupplyCoverageParallelEnv(roster="fixed")`` reset with ``seed + e`` and then unseeded,
episode after episode, bit for bit in its float32 observations (``tests/test_torchrl_env.py``).

Needs the ``clients`` extra (torchrl, tensordict, torch); ``import supply_env`` never imports
this module. numba's workqueue threading layer is selected before the first evaluation
(`supply_env.maths.threads.use_torch_friendly_threading`): the OpenMP one slows torch.
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    import torch
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase
except ImportError as exc:  # the optional dependency: say which extra provides it
    raise ImportError(
        f"supply_env.envs.torchrl needs torchrl and tensordict ({exc}); install the clients extra: "
        'pip install "supply_env[clients]"'
    ) from exc

from supply_env.envs.vector import SupplyCoverageVectorEnv, vector_env
from supply_env.maths.threads import use_torch_friendly_threading

__all__ = ["SupplyCoverageTorchRLEnv", "torchrl_env"]

GROUP = "robot"


class SupplyCoverageTorchRLEnv(EnvBase):
    """TorchRL environment over a `SupplyCoverageVectorEnv` (see the module docstring).

    Args:
        venv: the vector env to run (its ``num_envs`` is the batch size).
    """

    def __init__(self, venv: SupplyCoverageVectorEnv) -> None:
        if not isinstance(venv, SupplyCoverageVectorEnv):
            raise TypeError(f"venv must be a SupplyCoverageVectorEnv, got {type(venv).__name__}")
        use_torch_friendly_threading()
        e, n = venv.num_envs, venv.num_agents
        super().__init__(device="cpu", batch_size=torch.Size([e]))
        self.venv = venv
        self.num_agents = n
        d = venv.observation_layout.size
        space = venv.single_observation_space
        low = torch.as_tensor(np.broadcast_to(space.low, (e, n, d)).copy())
        high = torch.as_tensor(np.broadcast_to(space.high, (e, n, d)).copy())
        self.observation_spec = Composite(
            {
                GROUP: Composite(
                    {
                        "observation": Bounded(low=low, high=high, shape=torch.Size((e, n, d)), dtype=torch.float32),
                        "mask": Categorical(n=2, shape=torch.Size((e, n)), dtype=torch.bool),
                        "cost": Unbounded(shape=torch.Size((e, n)), dtype=torch.float64),
                    },
                    shape=(e, n),
                ),
                "team_cost": Unbounded(shape=torch.Size((e, 1)), dtype=torch.float64),
            },
            shape=(e,),
        )
        self.action_spec = Composite(
            {
                GROUP: Composite(
                    {"action": Bounded(low=-1.0, high=1.0, shape=torch.Size((e, n, 2)), dtype=torch.float32)},
                    shape=(e, n),
                )
            },
            shape=(e,),
        )
        self.reward_spec = Composite(
            {GROUP: Composite({"reward": Unbounded(shape=torch.Size((e, n, 1)), dtype=torch.float32)}, shape=(e, n))},
            shape=(e,),
        )
        self.done_spec = Composite(
            {
                key: Categorical(n=2, shape=torch.Size((e, 1)), dtype=torch.bool)
                for key in ("done", "terminated", "truncated")
            },
            shape=(e,),
        )
        self._seed: int | None = None
        self._current: tuple[np.ndarray, dict[str, Any]] | None = None  # first obs of started episodes
        self._pending = np.zeros(e, dtype=bool)  # ended copies whose next episode is not handed out

    # --- EnvBase ---------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        """The next full reset gives copy e the seed ``seed + e``."""
        self._seed = None if seed is None else int(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.venv.num_envs).numpy().astype(bool)
        if mask is None or self._current is None:
            obs, info = self.venv.reset(seed=self._seed)
            self._seed = None
            self._current = (obs, info)
            self._pending[:] = False
        else:
            for e in np.flatnonzero(mask & ~self._pending):  # a running copy: its next episode now
                self._current = self.venv.reset_at(int(e))
            self._pending &= ~mask
        obs, info = self._current
        zeros = np.zeros((self.venv.num_envs, 1), dtype=bool)
        return self._tensordict(obs, info, None, zeros, zeros)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get((GROUP, "action")).detach().cpu().numpy().astype(np.float64)
        obs, rewards, terminations, truncations, info = self.venv.step(actions)
        ended = np.asarray(info.get("_final_obs", np.zeros(self.venv.num_envs, dtype=bool)))
        self._current = (obs, info)
        last_obs, last_info = obs, info
        if np.any(ended):  # TorchRL's convention: the ended episode's last observation, done
            self._pending |= ended
            final = info["final_info"]
            last_obs = np.where(ended[:, None, None], info["final_obs"], obs)
            last_info = {
                "present": np.where(ended[:, None], final["present"], info["present"]),
                "cost": np.where(ended[:, None], final["cost"], info["cost"]),
                "team_cost": np.where(ended, final["team_cost"], info["team_cost"]),
            }
        return self._tensordict(last_obs, last_info, rewards, terminations[:, :1], truncations[:, :1])

    def _tensordict(self, obs, info, rewards, terminated, truncated) -> TensorDictBase:
        e, n = self.venv.num_envs, self.num_agents
        group = {
            "observation": torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32)),
            "mask": torch.from_numpy(np.ascontiguousarray(info["present"], dtype=bool)),
            "cost": torch.from_numpy(np.ascontiguousarray(info["cost"], dtype=np.float64)),
        }
        if rewards is not None:
            group["reward"] = torch.from_numpy(np.ascontiguousarray(rewards[..., None], dtype=np.float32))
        terminated = torch.from_numpy(np.ascontiguousarray(terminated))
        truncated = torch.from_numpy(np.ascontiguousarray(truncated))
        return TensorDict(
            {
                GROUP: TensorDict(group, batch_size=(e, n)),
                "team_cost": torch.from_numpy(np.asarray(info["team_cost"], dtype=np.float64).reshape(e, 1)),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
            batch_size=(e,),
        )


def torchrl_env(scenario: Any = "paper1", num_envs: int = 64, **env_kwargs: Any) -> SupplyCoverageTorchRLEnv:
    """`SupplyCoverageTorchRLEnv` over ``supply_env.vector_env(scenario, num_envs, **env_kwargs)``."""
    return SupplyCoverageTorchRLEnv(vector_env(scenario=scenario, num_envs=num_envs, **env_kwargs))
