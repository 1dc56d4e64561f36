"""The RL libraries users plug the env into, each through its own documented PettingZoo wrapper,
on every registered id with the env untouched: SuperSuit + Stable-Baselines3 and TorchRL here,
RLlib in ``tests/test_rllib.py`` (its own venv: RLlib pins gymnasium). The snippets of
``docs/clients.md`` run verbatim here too.

The libraries come from the ``clients`` extra. Without them these tests skip, unless
``SUPPLY_ENV_REQUIRE_CLIENTS=1`` (set by ``.ci/run``) says they must run.
"""

from __future__ import annotations

import copy
import importlib
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pettingzoo
import pytest

import supply_env  # noqa: F401  (registers the ids)
from supply_env.registration import ENV_IDS

IDS = list(ENV_IDS)
# Short episodes so that every test crosses several resets (paper1 draws a new team each time).
CYCLES = 4


def require(module: str):
    """Import ``module`` or skip (fail when SUPPLY_ENV_REQUIRE_CLIENTS=1)."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        if os.environ.get("SUPPLY_ENV_REQUIRE_CLIENTS") == "1":
            pytest.fail(
                f"SUPPLY_ENV_REQUIRE_CLIENTS=1 but {module} is not installed ({exc}); pip install -e '.[clients]'"
            )
        pytest.skip(f"{module} is not installed (pip install -e '.[clients]')")


def _flat_parameters(model) -> np.ndarray:
    return np.concatenate([p.detach().cpu().numpy().ravel() for p in model.policy.parameters()])


# --- SuperSuit + Stable-Baselines3 ------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_supersuit_vec_env_and_sb3_ppo_learn(env_id):
    """SuperSuit's documented SB3 recipe: one vec-env slot per robot (parameter sharing), two
    concatenated copies, PPO learning a few hundred steps across automatic resets."""
    ss = require("supersuit")
    from stable_baselines3 import PPO

    env = pettingzoo.make("parallel", env_id, max_cycles=CYCLES)
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="stable_baselines3")
    robots = len(env.possible_agents)
    assert venv.num_envs == 2 * robots
    n_steps = 8  # a rollout is 8 steps of every slot: two episodes of CYCLES steps each
    # no seed=: SB3 would call venv.seed(), which SuperSuit's ConcatVecEnv does not have
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=2 * robots, n_epochs=1, device="cpu")
    before = _flat_parameters(model)
    model.learn(total_timesteps=300)
    assert model.num_timesteps >= 300
    assert not np.array_equal(_flat_parameters(model), before)  # the updates really happened
    # the last rollout holds zeros for absent robots, and their presence flag says so
    presence = model.rollout_buffer.observations[..., -1]
    assert set(np.unique(presence)) <= {0.0, 1.0} and presence.any()
    if env_id.endswith(("SupplyCoverage-v0", "Paper1-v0")):
        assert not presence.all(), "paper1 draws teams smaller than 15 robots"
    venv.close()


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_env_checker_is_silent_on_the_gymnasium_view(env_id):
    """SB3's own checker (it warned when the actions were float64 and the observations float32)."""
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gymnasium.make(env_id, max_cycles=CYCLES).unwrapped)
    assert [str(w.message) for w in caught] == []


# --- TorchRL -------------------------------------------------------------------------------------
def _torchrl_env(env_id, **kwargs):
    require("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    return PettingZooWrapper(pettingzoo.make("parallel", env_id, max_cycles=CYCLES), **kwargs)


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("use_mask", [False, True])
def test_torchrl_pettingzoo_wrapper_specs_and_rollouts_across_resets(env_id, use_mask):
    """TorchRL's PettingZooWrapper (robots grouped as "robot", the default for names
    ``robot_<i>``): its spec check, then a rollout through several automatic resets; the
    present robots are the drawn team at every step, absent ones read zeros."""
    require("torchrl")
    from torchrl.envs.utils import check_env_specs

    env = _torchrl_env(env_id, use_mask=use_mask)
    assert list(env.group_map) == ["robot"]
    check_env_specs(env, seed=0)
    env.set_seed(1)
    steps = 4 * CYCLES + 2  # four resets
    rollout = env.rollout(steps, break_when_any_done=False)
    assert rollout.batch_size == (steps,)
    robots = rollout["next", "robot"]  # what each step returned
    observation = robots["observation"].numpy()  # (steps, N_max, D)
    present = robots["info", "present"].numpy().astype(bool)
    np.testing.assert_array_equal(observation[..., -1], present)  # the presence flag is the info
    assert not observation[~present].any()
    np.testing.assert_array_equal(robots["reward"].numpy()[..., 0][~present], 0.0)
    assert np.all(robots["reward"].numpy()[..., 0][present] < 0)
    cost = robots["info", "team_cost"].numpy()
    assert np.all(cost > 0)
    if "Hardware" not in env_id:  # TorchRL stores info as float32: the arena's ~1e52 reads inf
        assert np.all(np.isfinite(cost))
    ends = rollout["next", "done"].numpy().ravel()
    if use_mask:  # with the fixed roster every possible robot is live until the episode ends
        mask = robots["mask"].numpy()
        np.testing.assert_array_equal(mask, np.repeat(~ends[:, None], mask.shape[1], axis=1))
    assert ends.sum() == steps // CYCLES  # done after every CYCLES steps, and reset
    if env_id.endswith(("SupplyCoverage-v0", "Paper1-v0")):
        first = rollout["robot", "info", "present"].numpy().astype(bool)  # at each step's start
        team_sizes = {int(first[t].sum()) for t in range(0, steps, CYCLES)}
        assert len(team_sizes) > 1, "the team size changes across resets"


def test_torchrl_actions_reach_the_env():
    """The rollout's actions are what moved the robots (checked against a copy of the env taken
    at the reset, stepped with the same actions), so the wrapper is not merely shaping tensors."""
    require("torchrl")
    env = _torchrl_env("supply_env/SupplyCoveragePaper2-v0")
    env.set_seed(3)
    start = env.reset()
    bare = copy.deepcopy(env._env)  # the wrapped ParallelEnv, as it is at the reset
    rollout = env.rollout(CYCLES - 1, auto_reset=False, tensordict=start)
    actions = rollout["robot", "action"].numpy()
    for t in range(CYCLES - 1):
        observations, *_ = bare.step({a: actions[t, i] for i, a in enumerate(bare.possible_agents)})
        expected = np.stack([observations[a] for a in bare.possible_agents])
        np.testing.assert_array_equal(rollout["next", "robot", "observation"][t].numpy(), expected)


def test_torchrl_gym_env_on_the_centralised_view():
    """TorchRL's GymEnv builds the Gymnasium view (it passes ``frameskip`` first and drops it on
    Python's "unexpected keyword argument" error, which the view's message keeps)."""
    require("torchrl")
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = GymEnv("supply_env/SupplyCoveragePaper2-v0", max_cycles=CYCLES)
    check_env_specs(env, seed=0)
    rollout = env.rollout(2 * CYCLES, break_when_any_done=False)
    assert rollout["next", "done"].sum() == 2


# --- docs/clients.md: every snippet runs verbatim -------------------------------------------------
DOC = Path(__file__).resolve().parents[1] / "docs" / "clients.md"


def doc_snippets() -> dict[str, str]:
    """The python code blocks of docs/clients.md, keyed by the library they use."""
    blocks = re.findall(r"^```python\n(.*?)^```", DOC.read_text(), flags=re.S | re.M)
    keys = {"supersuit": "import supersuit", "torchrl": "from torchrl", "rllib": "from ray.rllib"}
    found = {}
    for block in blocks:
        for key, marker in keys.items():
            if marker in block:
                assert key not in found, f"two {key} snippets in {DOC}"
                found[key] = block
    assert set(found) == set(keys), f"{DOC} must have one snippet for each of {sorted(keys)}, found {sorted(found)}"
    return found


def run_snippet(code: str, timeout: float = 600) -> str:
    """Run a snippet as its own script (as a reader would paste it); returns its stdout."""
    env = {**os.environ, "MPLBACKEND": "Agg"}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, env=env)
    assert run.returncode == 0, run.stderr[-4000:]
    return run.stdout


def test_docs_supersuit_snippet_runs_verbatim():
    require("supersuit")
    out = run_snippet(doc_snippets()["supersuit"])
    assert int(out.split()[-1]) >= 1000  # the snippet prints model.num_timesteps


def test_docs_torchrl_snippet_runs_verbatim():
    require("torchrl")
    out = run_snippet(doc_snippets()["torchrl"])
    assert "torch.Size([250, 15, 59])" in out, out
