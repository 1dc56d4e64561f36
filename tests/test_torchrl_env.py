"""The native TorchRL env over the batched env: TorchRL's spec check, and the same numbers as
the vector env through episode ends and partial resets."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torchrl")
import torch  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import supply_env  # noqa: E402
from supply_env.envs.torchrl import SupplyCoverageTorchRLEnv, torchrl_env  # noqa: E402


@pytest.mark.parametrize("scenario", ["paper1", "paper2"])
def test_check_env_specs(scenario):
    env = torchrl_env(scenario, num_envs=3, max_cycles=3, tau=32.0)
    check_env_specs(env, seed=0)
    assert env.batch_size == (3,)


def test_steps_equal_the_vector_env_across_episode_ends():
    kwargs = dict(scenario="paper1", num_envs=3, max_cycles=3, tau=32.0)
    env = torchrl_env(**kwargs)
    twin = supply_env.vector_env(**kwargs)
    env.set_seed(7)
    td = env.reset()
    obs, info = twin.reset(seed=7)
    np.testing.assert_array_equal(td["robot", "observation"].numpy(), obs)
    rng = np.random.default_rng(0)
    sizes = set()
    for _ in range(10):  # three episode ends
        actions = rng.uniform(-1, 1, (3, twin.num_agents, 2)).astype(np.float32)
        td.set(("robot", "action"), torch.from_numpy(actions))
        out, td = env.step_and_maybe_reset(td)
        obs, rewards, _, truncations, info = twin.step(actions.astype(np.float64))
        ended = info.get("_final_obs", np.zeros(3, dtype=bool))
        step = out["next"]
        last = np.where(ended[:, None, None], info["final_obs"], obs) if ended.any() else obs
        np.testing.assert_array_equal(step["robot", "observation"].numpy(), last)
        np.testing.assert_array_equal(step["robot", "reward"].numpy()[..., 0], rewards.astype(np.float32))
        np.testing.assert_array_equal(step["done"].numpy()[:, 0], truncations[:, 0])
        before = info["final_info"] if ended.any() else info
        np.testing.assert_array_equal(step["team_cost"].numpy()[:, 0], before["team_cost"])
        np.testing.assert_array_equal(step["robot", "mask"].numpy(), before["present"])
        # after step_and_maybe_reset: the ended copies hold their next episode's first observation
        np.testing.assert_array_equal(td["robot", "observation"].numpy(), obs)
        np.testing.assert_array_equal(td["robot", "mask"].numpy(), info["present"])
        sizes |= set(info["present"].sum(axis=1).tolist())
    assert len(sizes) > 1  # variable teams across resets


def test_restarting_a_running_copy_starts_its_next_episode():
    """A "_reset" of a running copy resets that copy only (`reset_at`): it then holds the next
    episode of its generator, as a ParallelEnv reset without a seed, and the other copy runs on."""
    kwargs = dict(scenario="paper2", num_envs=2, max_cycles=5, tau=32.0)
    env = torchrl_env(**kwargs)
    env.set_seed(3)
    td = env.reset()
    td.set(("robot", "action"), torch.full((2, env.num_agents, 2), 0.4))
    td = env.step(td)["next"]
    running = td["robot", "observation"].numpy()[1].copy()
    td.set("_reset", torch.tensor([[True], [False]]))
    td = env.reset(td)
    par = supply_env.parallel_env(scenario="paper2", max_cycles=5, tau=32.0)
    par.reset(seed=3)
    obs, _ = par.reset()  # the next draw of copy 0's generator
    want = np.stack([obs[a] for a in par.possible_agents])
    np.testing.assert_array_equal(td["robot", "observation"].numpy()[0], want)
    np.testing.assert_array_equal(td["robot", "observation"].numpy()[1], running)
    assert list(env.venv.num_steps) == [0, 1]
    with pytest.raises(TypeError, match="venv must be a SupplyCoverageVectorEnv"):
        SupplyCoverageTorchRLEnv("paper2")  # type: ignore[arg-type]
