"""The step features of the observation (``step_features=True``; supply_env.envs.layouts.step_block).

Lloyd's step is `LloydController`'s command over v_max; the coupling step is the rest of the
local descent direction of J, built from `supply_env.maths.cost_gradient`, whose two parts add
up to J's gradient (checked against central differences of J); the clock is steps over
max_cycles. Without the option the layout and the observations are what they were.
"""

from __future__ import annotations

import numpy as np
import pytest

import supply_env
from supply_env.control.controllers import LloydController
from supply_env.envs.layouts import STEP_SIZE, ObservationLayout
from supply_env.maths.cost_gradient import cell_gradient, explicit_gradient
from supply_env.maths.coverage import evaluate

FLOAT32_EPS = float(np.finfo(np.float32).eps)


def present_rows(env, obs):
    return np.stack([obs[a] for a in env.possible_agents if a in obs])[: env.scenario.num_robots]


def test_without_the_option_the_layout_is_unchanged():
    plain = supply_env.parallel_env(scenario="paper1")
    steps = supply_env.parallel_env(scenario="paper1", step_features=True)
    assert plain.observation_layout == ObservationLayout(2, 2, 6, presence=True)
    assert plain.observation_layout.size == 59  # the table of the env's docstring
    assert steps.observation_layout.size == 59 + STEP_SIZE
    a, _ = plain.reset(seed=3)
    b, _ = steps.reset(seed=3)
    lay = plain.observation_layout
    for agent in plain.agents:  # every entry before the step block, and the presence flag, agree
        np.testing.assert_array_equal(b[agent][: lay.features_size], a[agent][: lay.features_size])
        assert b[agent][-1] == a[agent][-1]


def test_lloyd_step_is_the_lloyd_controllers_command_over_v_max():
    env = supply_env.parallel_env(scenario="paper2", step_features=True, tau=16.0)
    obs, _ = env.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
    fields = env.observation_layout.unpack(present_rows(env, obs))
    sc = env.scenario
    p = np.asarray(env.positions)[: sc.num_robots]
    expected = LloydController(tau=16.0).compute(sc, p).velocities / sc.v_max
    # float32 rounding of entries of magnitude <= 1
    np.testing.assert_allclose(fields["lloyd_step"], expected, rtol=0, atol=FLOAT32_EPS)
    assert np.all(np.hypot(*fields["coupling_step"].T) <= 1.0 + FLOAT32_EPS)
    assert np.abs(fields["coupling_step"]).max() > 0.01  # it says something


def test_coupling_step_is_the_local_cell_gradient_per_mass():
    env = supply_env.parallel_env(scenario="paper1", step_features=True, tau=16.0)
    obs, _ = env.reset(seed=5)
    sc = env.scenario
    p = np.asarray(env.positions)[: sc.num_robots]
    cov = evaluate(sc, p, derivatives=True, pairwise=True, tau=16.0)
    grad = cell_gradient(cov.member, cov.mass, cov.centroid, p, cov.dmass_dp_all, cov.dcentroid_dp_all, cov.neighbours)
    mass = np.where(cov.member, cov.mass, 0.0).sum(axis=0)[:, None]
    velocity = -grad / mass / sc.dt / sc.v_max
    velocity *= np.minimum(1.0, 1.0 / np.hypot(*velocity.T))[:, None]
    fields = env.observation_layout.unpack(present_rows(env, obs))
    np.testing.assert_allclose(fields["coupling_step"], velocity, rtol=0, atol=FLOAT32_EPS)


@pytest.mark.parametrize("name", ["paper1", "paper2"])
def test_the_two_parts_add_up_to_the_gradient_of_j(name):
    """Central differences of J with step h: truncation ~ h^2 |J'''|, rounding ~ u |J| / h;
    h = 1e-5 m on a 2 m square keeps both far below the 1e-6 relative asked of the derivatives."""
    env = supply_env.parallel_env(scenario=name)
    env.reset(seed=10000)
    sc = env.scenario
    p = np.asarray(sc.positions, dtype=np.float64)
    cov = evaluate(sc, p, derivatives=True, pairwise=True)
    grad = cell_gradient(cov.member, cov.mass, cov.centroid, p, cov.dmass_dp_all, cov.dcentroid_dp_all)
    grad = grad + explicit_gradient(cov.member, cov.mass, cov.centroid, p)
    h, numeric = 1e-5, np.zeros_like(p)
    for index in np.ndindex(*p.shape):
        up, down = p.copy(), p.copy()
        up[index] += h
        down[index] -= h
        numeric[index] = (evaluate(sc, up).total_cost - evaluate(sc, down).total_cost) / (2 * h)
    np.testing.assert_allclose(grad, numeric, rtol=0, atol=1e-6 * np.abs(numeric).max())


def test_neighbours_restricts_the_sum_and_all_true_restores_it():
    env = supply_env.parallel_env(scenario="paper1")
    env.reset(seed=2)
    sc = env.scenario
    p = np.asarray(sc.positions, dtype=np.float64)
    cov = evaluate(sc, p, derivatives=True, pairwise=True)
    args = (cov.member, cov.mass, cov.centroid, p, cov.dmass_dp_all, cov.dcentroid_dp_all)
    full = cell_gradient(*args)
    everyone = np.ones_like(cov.neighbours)
    np.testing.assert_array_equal(cell_gradient(*args, everyone), full)
    local = cell_gradient(*args, cov.neighbours)
    assert not np.array_equal(local, full)  # the density's pull on farther cells is left out
    # batch axes: a stack of two copies gives each copy's own result
    stacked = cell_gradient(*(np.stack([a, a]) for a in args), np.stack([cov.neighbours] * 2))
    np.testing.assert_array_equal(stacked[1], local)


def test_step_features_must_be_a_bool():
    with pytest.raises((TypeError, ValueError), match="step_features"):
        supply_env.parallel_env(scenario="paper1", step_features="yes")


def test_elapsed_is_the_fraction_of_the_episode_and_zero_without_a_horizon():
    env = supply_env.parallel_env(scenario="paper1", step_features=True, max_cycles=4)
    obs, _ = env.reset(seed=1)
    seen = [present_rows(env, obs)]
    for _ in range(4):
        obs, *_ = env.step({a: np.zeros(2, np.float32) for a in env.agents})  # the last truncates
        seen.append(present_rows(env, obs))
    lay = env.observation_layout
    np.testing.assert_array_equal([lay.unpack(x)["elapsed"][0] for x in seen], np.float32([0, 0.25, 0.5, 0.75, 1.0]))
    endless = supply_env.parallel_env(scenario="paper1", step_features=True, max_cycles=None)
    endless.reset(seed=1)
    obs, *_ = endless.step({a: np.zeros(2, np.float32) for a in endless.agents})
    assert np.all(lay.unpack(present_rows(endless, obs))["elapsed"] == 0.0)
