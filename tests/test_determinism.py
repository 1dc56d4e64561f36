"""Determinism across processes: the same seed gives the same trajectory, bit for bit.

Two fresh interpreters (with different ``PYTHONHASHSEED``, so nothing may depend on set or
dict-of-str ordering) each run, for 1000 steps:

* the PettingZoo env on ``"paper1"`` (team size, supplies and positions drawn from the reset
  seed) with seeded random actions, some outside the unit disk (so the disk scaling and the
  boundary projection are exercised), hashing positions, rewards, observations and the global
  state after every step; and
* `supply_env.simulate` of the QP controller on a seeded ``paper(2)`` draw, hashing positions,
  realised velocities, commands and costs.

The hashes must agree exactly. A coarse quadrature (``tau = 30``) keeps each process at
~30 s; determinism does not depend on the accuracy. A different seed must change the hashes,
so the comparison is not vacuous.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

STEPS = 1000
TAU = 30.0

CHILD = r"""
import hashlib, json, sys
import numpy as np
import supply_env
from supply_env.problem import scenarios
from supply_env.control.controllers import QPController

seed, steps, tau = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
env = supply_env.parallel_env(scenario="paper1", tau=tau, max_cycles=None, reward=0.5)
env.reset(seed=seed)
rng = np.random.default_rng(seed)
h = hashlib.sha256()
checkpoints = []
for t in range(steps):
    actions = {a: rng.uniform(-1.2, 1.2, 2) for a in env.agents}
    obs, rewards, terminations, truncations, infos = env.step(actions)
    h.update(env.positions.tobytes())
    h.update(np.array([rewards[a] for a in env.agents]).tobytes())
    h.update(b"".join(obs[a].tobytes() for a in env.agents))
    h.update(env.state().tobytes())
    if (t + 1) % 100 == 0:
        checkpoints.append(h.hexdigest())
traj = supply_env.simulate(scenarios.paper(2, seed=seed), QPController(tau=tau), steps, tau=tau)
hs = hashlib.sha256()
for array in (traj.positions, traj.velocities, traj.commands, traj.total_cost):
    hs.update(np.ascontiguousarray(array).tobytes())
finite = bool(np.all(np.isfinite(traj.positions)) and np.all(np.isfinite(traj.total_cost)))
print(json.dumps({"env": checkpoints, "simulate": hs.hexdigest(), "finite": finite,
                  "num_robots": len(env.agents)}))
"""


def _run(seed: int, steps: int, hash_seed: str) -> dict:
    env = {**os.environ, "PYTHONHASHSEED": hash_seed, "MPLBACKEND": "Agg"}
    done = subprocess.run(
        [sys.executable, "-c", CHILD, str(seed), str(steps), str(TAU)],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_same_seed_same_trajectory_bit_for_bit_across_processes():
    first = _run(seed=11, steps=STEPS, hash_seed="0")
    second = _run(seed=11, steps=STEPS, hash_seed="4242")
    assert first["finite"] and second["finite"]
    assert len(first["env"]) == STEPS // 100
    # checkpoints every 100 steps: on a mismatch, the first differing one says when it diverged
    for k, (a, b) in enumerate(zip(first["env"], second["env"])):
        assert a == b, f"env trajectories diverge between steps {100 * k} and {100 * (k + 1)}"
    assert first["simulate"] == second["simulate"]
    # the hashes do see the trajectory: another seed (a short run suffices) changes them
    other = _run(seed=12, steps=100, hash_seed="0")
    assert other["env"][0] != first["env"][0]
    assert other["simulate"] != _run(seed=11, steps=100, hash_seed="0")["simulate"]
