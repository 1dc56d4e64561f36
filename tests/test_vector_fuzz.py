"""Hypothesis fuzz of the vector env over random scenario families, through autoresets.

A *family* is a callable ``rng -> Scenario`` (the Scenario API's way to give an env a new
problem every episode): each draw picks its own team size, demand count, supplies, demands
and convex region (a random hull, rotated, scaled and moved), with at most ``max_robots``
robots and ``max_demands`` demands (the env pads to those). A few copies run through several
short episodes with random actions, some huge; every observation, reward and final
observation must be finite and no step may raise. Examples are derandomised (a fixed
hypothesis seed), so a run is reproducible.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

import supply_env
from supply_env import Scenario

MAX_LOG_RANGE = 400.0  # nats of log-density across the region (float64 overflows past ~709)


def _convex_region(rng: np.random.Generator, scale: float) -> np.ndarray:
    points = rng.uniform(-1.0, 1.0, size=(int(rng.integers(3, 10)), 2))
    region = points[ConvexHull(points).vertices]
    theta = rng.uniform(0.0, 2.0 * np.pi)
    rotation = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    return scale * region @ rotation.T + rng.uniform(-3.0, 3.0, size=2)


def _inside(region: np.ndarray, rng: np.random.Generator, count: int) -> np.ndarray:
    """Points inside the convex region: random convex combinations of its vertices."""
    return rng.dirichlet(np.full(len(region), 0.7), size=count) @ region


class Family:
    """Random scenarios of up to ``max_robots`` robots, ``max_demands`` demands, ``k`` resources."""

    def __init__(self, max_robots: int, max_demands: int, k: int, scale: float, zero_p: float):
        self.max_robots, self.max_demands, self.k, self.scale, self.zero_p = max_robots, max_demands, k, scale, zero_p

    def __call__(self, rng: np.random.Generator) -> Scenario:
        n, m = int(rng.integers(1, self.max_robots + 1)), int(rng.integers(1, self.max_demands + 1))
        region = _convex_region(rng, self.scale)
        supplies = np.where(rng.random((n, self.k)) < self.zero_p, 0.0, rng.uniform(0.0, 20.0, (n, self.k)))
        demands = np.where(rng.random((m, self.k)) < self.zero_p, 0.0, rng.uniform(0.0, 50.0, (m, self.k)))
        diameter = max(np.hypot(*(a - b)) for a in region for b in region)
        # log phi spans diameter^2 / sigma^2-ish nats: keep it within MAX_LOG_RANGE (as test_properties)
        sigma = max(0.12, diameter**2 / MAX_LOG_RANGE)
        return Scenario(
            region=region,
            demand_locations=_inside(region, rng, m),
            demands=demands,
            supplies=supplies,
            positions=_inside(region, rng, n),
            sigma=sigma,
            v_max=float(rng.choice([0.1, 1.0])),
        )


@settings(max_examples=8, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    max_robots=st.integers(1, 7),
    max_demands=st.integers(1, 3),
    k=st.integers(1, 3),
    scale=st.sampled_from([0.05, 1.0, 2.5]),
    zero_p=st.sampled_from([0.0, 0.5]),
    num_envs=st.integers(1, 3),
    max_cycles=st.integers(2, 4),
    delivery=st.booleans(),
    reward=st.sampled_from(["individual", "team", 0.5]),
    seed=st.integers(0, 2**31 - 1),
)
def test_random_families_stay_finite_through_autoresets(
    max_robots, max_demands, k, scale, zero_p, num_envs, max_cycles, delivery, reward, seed
):
    family = Family(max_robots, max_demands, k, scale, zero_p)
    env = supply_env.vector_env(
        scenario=family,
        num_envs=num_envs,
        max_cycles=max_cycles,
        max_robots=max_robots,
        max_demands=max_demands,
        delivery=delivery,
        reward=reward,
        tau=6,
        num_threads=1,
    )
    rng = np.random.default_rng(seed)
    observations, _ = env.reset(seed=seed)
    assert observations.shape == (num_envs, max_robots, env.observation_layout.size)
    assert np.all(np.isfinite(observations))
    ended = 0
    for step in range(2 * max_cycles + 1):  # every copy ends (and is reset) at least twice
        actions = rng.uniform(-1.0, 1.0, (num_envs, max_robots, 2)) * (1e6 if step % 3 == 2 else 1.0)
        present = env.present.copy()  # the stepped episode's team (an autoreset draws the next)
        observations, rewards, terminations, truncations, info = env.step(actions)
        assert np.all(np.isfinite(observations)), step
        assert np.all(np.isfinite(rewards)), step
        assert np.all(rewards[~present] == 0.0)  # padded slots earn nothing
        done = terminations[:, 0] | truncations[:, 0]
        if np.any(done):
            assert np.all(np.isfinite(np.asarray(info["final_obs"])[done]))
        ended += int(np.count_nonzero(done))
        assert np.all(np.isfinite(env.positions)), step
    assert ended >= 2 * num_envs
    env.close()
