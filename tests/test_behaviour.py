"""Behaviour fingerprints: seeded rollouts hashed bit for bit, against hashes recorded at 9d4be70.

The one-engine refactor (issue 22) must not change a bit of what users get. Each entry hashes the
float64 bytes of one seeded computation: ParallelEnv rollouts (paper1, paper2, hardware1, delivery,
team reward with log1p and the variable roster), the vector env through autoresets, ``evaluate``
with every derivative (pairwise too), ``simulate`` with and without collision avoidance and with
hidden capacities, a ``QPPolicy`` episode, and a short committed-model evaluation through the CLI.

Bits depend on the compiled target (numba's CPU name and features) and on numpy's SIMD kernels, so
the reference is keyed by that target: a machine whose target was never recorded skips with the
command that records it (``python -m tests.test_behaviour --record``, run at the commit whose
behaviour is the reference). The value-level agreement across CPUs is the other tests' business,
with tolerances derived from rounding.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

REFERENCE = Path(__file__).with_name("behaviour_hashes.json")


def target() -> str:
    """The compiled target the bits depend on: numba's CPU name and features, numpy's SIMD."""
    import llvmlite.binding as llvm
    from numba.core import config
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    import supply_env.maths.coverage  # noqa: F401  (applies supply_env's numba target choice first)

    name = config.CPU_NAME or llvm.get_host_cpu_name()
    features = config.CPU_FEATURES or (llvm.get_host_cpu_features().flatten() if config.CPU_NAME is None else "")
    digest = hashlib.sha256(str(features).encode()).hexdigest()[:12]
    simd = ",".join(x for x in __cpu_dispatch__ if __cpu_features__.get(x))
    return f"numba {name} features {digest}; numpy {np.__version__} simd {simd}"


def h(*arrays):
    m = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        m.update(str(a.dtype).encode() + str(a.shape).encode())
        m.update(a.tobytes())
    return m.hexdigest()[:16]


def env_rollout(steps=40, **kw):
    import supply_env

    env = supply_env.parallel_env(**kw)
    rng = np.random.default_rng(123)
    obs, infos = env.reset(seed=7)
    parts = [np.stack([obs[a] for a in env.possible_agents])]
    for _ in range(steps):
        if not env.agents:
            break
        act = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(act)
        parts.append(np.stack([obs[a] for a in env.possible_agents]))
        parts.append(np.array([rew[a] for a in env.possible_agents]))
        parts.append(np.array([infos[a]["cost"] for a in env.possible_agents]))
        parts.append(np.array([infos[a]["team_cost"] for a in env.possible_agents]))
    parts.append(env.state())
    return h(*parts)


def vector_rollout():
    import supply_env

    venv = supply_env.vector_env(scenario="paper1", num_envs=3, max_cycles=12)
    rng = np.random.default_rng(5)
    obs, info = venv.reset(seed=11)
    parts = [obs]
    for _ in range(30):
        a = rng.uniform(-1, 1, venv.action_space.shape).astype(np.float32)
        obs, rew, term, trunc, info = venv.step(a)
        parts += [obs, rew, term, trunc]
    return h(*parts)


def evaluate_all():
    from supply_env.maths import coverage
    from supply_env.problem import scenarios

    out = []
    for k in (1, 2):
        sc = scenarios.paper(k, seed=3)
        rng = np.random.default_rng(k)
        v = rng.normal(scale=0.05, size=(sc.num_robots, 2))
        for tm in ("paper", "full"):
            cov = coverage.evaluate(sc, sc.positions, v, derivatives=True, time_mode=tm, pairwise=True)
            names = [
                "mass",
                "centroid",
                "cost",
                "log_mass",
                "log_cost",
                "dmass_dp",
                "dcentroid_dp",
                "dcost_dp",
                "dmass_dt",
                "dcentroid_dt",
                "dcost_dt",
                "dlog_mass_dp",
                "dlog_mass_dt",
                "dcost_dp_over_mass",
                "dcost_dt_over_mass",
                "dmass_dp_all",
                "dcentroid_dp_all",
                "neighbours",
                "num_points",
            ]
            out.append(h(*[getattr(cov, n) for n in names], np.array([cov.total_cost, cov.log_total_cost])))
    return h(*[np.frombuffer(s.encode(), np.uint8) for s in out])


def simulate_pair():
    from supply_env import simulate
    from supply_env.control.controllers import QPController
    from supply_env.control.safety import CollisionAvoidance
    from supply_env.problem import scenarios

    sc = scenarios.paper(1, seed=4)
    t1 = simulate(sc, QPController(), 40)
    t2 = simulate(sc, QPController(collision_avoidance=CollisionAvoidance(min_distance=0.15)), 40)
    t3 = simulate(sc, QPController(hidden_capacity=True), 25)
    return {
        "simulate": h(t1.positions, t1.total_cost, t1.commands),
        "simulate_ca": h(t2.positions, t2.total_cost, t2.commands),
        "simulate_hidden": h(t3.positions, t3.total_cost),
    }


def qp_policy_episode():
    import supply_env
    from supply_env.policies.scripted import QPPolicy

    env = supply_env.parallel_env(scenario="paper2", max_cycles=30)
    pol = QPPolicy(env)
    obs, _ = env.reset(seed=2)
    parts = []
    while env.agents:
        obs, rew, *_ = env.step(pol(obs))
        parts.append(np.array([rew[a] for a in env.possible_agents]))
    return h(*parts)


def model_eval():
    """Short committed-model evaluation through the project's own harness (CLI)."""
    with tempfile.TemporaryDirectory() as d:
        cmd = [
            sys.executable,
            "-m",
            "supply_env.cli",
            "evaluate",
            "--policies",
            "default",
            "qp",
            "lloyd",
            "--episodes",
            "2",
            "--seed",
            "10000",
            "--out-dir",
            d,
            "--progress-bar",
            "false",
            "--max-cycles",
            "25",
        ]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            return "error: " + (r.stderr.strip().splitlines() or ["?"])[-1]
        rows = []
        for f in ("episodes.csv", "summary.csv"):
            rows.append(open(os.path.join(d, f)).read())
        return hashlib.sha256("".join(rows).encode()).hexdigest()[:16]


def fingerprints() -> dict[str, str]:
    entries = {
        "env_paper1": env_rollout(scenario="paper1"),
        "env_paper2": env_rollout(scenario="paper2"),
        "env_hardware1": env_rollout(scenario="hardware1"),
        "env_delivery_paper1": env_rollout(scenario="paper1", delivery=True),
        "env_paper1_team_log1p_variable": env_rollout(
            scenario="paper1", reward="team", reward_transform="log1p", roster="variable"
        ),
        "vector_autoreset": vector_rollout(),
        "evaluate_derivatives": evaluate_all(),
        **simulate_pair(),
        "qp_policy_episode": qp_policy_episode(),
        "model_eval_cli": model_eval(),
    }
    return entries


@pytest.mark.slow
def test_behaviour_is_unchanged_bit_for_bit():
    recorded = json.loads(REFERENCE.read_text())
    key = target()
    if key not in recorded:
        pytest.skip(f"no fingerprints recorded for this target ({key}); see the module docstring")
    now = fingerprints()
    changed = {k: (v, recorded[key].get(k)) for k, v in now.items() if recorded[key].get(k) != v}
    assert not changed, f"behaviour changed (now, recorded): {changed}"


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python -m tests.test_behaviour --record")
    data = json.loads(REFERENCE.read_text()) if REFERENCE.exists() else {}
    data[target()] = fingerprints()
    REFERENCE.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    print(f"recorded {target()} in {REFERENCE}")
