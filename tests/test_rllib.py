"""RLlib's PPO (new API stack, one policy shared by every robot) through RLlib's own PettingZoo
wrapper, ``ParallelPettingZooEnv``, on every registered id, on a local Ray.

RLlib pins gymnasium (ray 2.61.0: gymnasium 1.2.2), so ``.ci/run`` runs this file in a second
venv with the ``rllib`` extra. Without Ray it skips, unless ``SUPPLY_ENV_REQUIRE_RLLIB=1``
(set by ``.ci/run`` in that venv) says it must run.
"""

from __future__ import annotations

import importlib
import os

import numpy as np
import pettingzoo
import pytest

from supply_env.registration import ENV_IDS  # importing supply_env registers the ids
from tests.test_clients import doc_snippets, run_snippet

CYCLES = 4  # short episodes: a 32-step batch spans eight of them, with new teams on paper1
BATCH = 32


def _require_ray():
    try:
        return importlib.import_module("ray")
    except ImportError as exc:
        if os.environ.get("SUPPLY_ENV_REQUIRE_RLLIB") == "1":
            pytest.fail(f"SUPPLY_ENV_REQUIRE_RLLIB=1 but ray is not installed ({exc}); pip install -e '.[rllib]'")
        pytest.skip("ray is not installed (pip install -e '.[rllib]', in its own venv)")


def test_docs_rllib_snippet_runs_verbatim():
    """docs/clients.md's RLlib snippet, as its own script (it starts and stops its own Ray, so
    this test comes before the ones that share the module's Ray)."""
    _require_ray()
    out = run_snippet(doc_snippets()["rllib"])
    assert int(float(out.split()[-1])) >= 200  # the snippet prints the env steps sampled


@pytest.fixture(scope="module")
def local_ray():
    ray = _require_ray()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _creator(env_id):
    def make(config):
        # Ray's workers unpickle this function without running the driver's imports; importing
        # supply_env registers the ids there too.
        from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

        import supply_env  # noqa: F401

        return ParallelPettingZooEnv(pettingzoo.make("parallel", env_id, max_cycles=CYCLES))

    return make


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_rllib_ppo_with_one_shared_policy_trains(local_ray, env_id):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    name = env_id.replace("/", "_")
    register_env(name, _creator(env_id))
    config = (
        PPOConfig()
        .environment(name)
        .env_runners(num_env_runners=1)
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, episode, **kwargs: "shared")
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={"shared": RLModuleSpec()}))
        .training(train_batch_size_per_learner=BATCH, minibatch_size=BATCH, num_epochs=1)
    )
    algo = config.build_algo()
    try:
        robots = len(pettingzoo.make("parallel", env_id).possible_agents)
        before = {k: v.copy() for k, v in algo.get_module("shared").get_state().items()}
        result = algo.train()
        after = algo.get_module("shared").get_state()
    finally:
        algo.stop()
    runners, learner = result["env_runners"], result["learners"]["shared"]
    assert runners["num_env_steps_sampled_lifetime"] >= BATCH
    assert runners["num_episodes_lifetime"] >= BATCH // CYCLES - 1  # automatic resets happened
    # every possible robot is an agent of every episode, mapped to the one shared policy
    assert len(runners["num_agent_steps_sampled_lifetime"]) == robots
    assert learner["num_module_steps_trained_lifetime"] >= BATCH * robots
    assert np.isfinite(learner["total_loss"]) and np.isfinite(runners["episode_return_mean"])
    changed = [k for k in after if not np.array_equal(np.asarray(after[k]), np.asarray(before[k]))]
    assert changed, "the learner's update reached the env runner's module"
