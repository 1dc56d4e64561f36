"""Throughput of the environment through the RL libraries' own wrappers, against the bare env.

One env step is every robot acting once. Measured on ``supply_env/SupplyCoveragePaper2-v0``
(paper scenario 2: a team of 10) with its scenario fixed to one draw (seed 0), so that every
variant steps the same configuration whatever its speed (the step cost depends on the drawn
demands), in episodes of 50 steps so that resets are included:

- ``bare``: the PettingZoo ParallelEnv itself (the reference of every ratio);
- ``supersuit+sb3``: SuperSuit's ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1(...,
  base_class="stable_baselines3")``, stepped as SB3 steps it (``step_async`` / ``step_wait``);
- ``torchrl`` (``group_map`` default: one group ``robot``) and ``torchrl per-agent groups``
  (``MarlGroupMapType.ONE_GROUP_PER_AGENT``): TorchRL's ``PettingZooWrapper``, stepped as its
  collectors do (``step_and_maybe_reset``);
- ``torchrl gym view``: TorchRL's ``GymEnv`` on the centralised Gymnasium view of the same id
  (one joint tensor per step, no per-agent conversion), and ``gym view`` (bare) beside it;
- ``batched E=k`` and ``torchrl native E=k``: the batched env (`supply_env.vector_env`, k
  copies of the same draw) bare, and behind the native TorchRL env
  (`supply_env.envs.torchrl.SupplyCoverageTorchRLEnv`, stepped with ``step_and_maybe_reset``);
  their steps/s count env steps, k per call (E = 1 is the like-for-like comparison with
  ``torchrl``, TorchRL's PettingZooWrapper on one env);
- ``rllib``: RLlib's ``ParallelPettingZooEnv``. RLlib pins its own gymnasium, so it runs in
  its own venv: pass that venv's python with ``--rllib-python``; that process measures its own
  bare reference, and its ratio is against it.

Actions are drawn beforehand (sampling is not timed). The variants are measured in alternating
rounds; each figure is the median over rounds, in wall time and in this process's CPU time
(the steadier figure on a shared machine).

    python benchmarks/bench_clients.py [--seconds 2] [--rounds 3] [--rllib-python .venv-rllib/bin/python]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np
import pettingzoo

from supply_env.problem import scenarios  # importing supply_env registers the ids

ENV_ID = "supply_env/SupplyCoveragePaper2-v0"
SCENARIO = scenarios.paper(2, seed=0)
EPISODE = 50


def timed(step: Callable[[int], None], seconds: float) -> tuple[float, float]:
    """(steps per wall second, steps per CPU second) of ``step(k)`` for k = 0, 1, ..."""
    steps, wall, cpu = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - wall < seconds:
        step(steps)
        steps += 1
    return steps / (time.perf_counter() - wall), steps / (time.process_time() - cpu)


def parallel_env():
    return pettingzoo.make("parallel", ENV_ID, scenario=SCENARIO, max_cycles=EPISODE)


def random_joint_actions(count: int, robots: int) -> np.ndarray:
    return np.random.default_rng(0).uniform(-1.0, 1.0, (count, robots, 2)).astype(np.float32)


def bare_stepper(actions: np.ndarray) -> Callable[[int], None]:
    env = parallel_env()
    env.reset(seed=0)
    agents = list(env.possible_agents)
    dicts = [dict(zip(agents, a)) for a in actions]

    def step(k: int) -> None:
        env.step(dicts[k % len(dicts)])
        if not env.agents:
            env.reset()

    return step


def supersuit_stepper(actions: np.ndarray) -> Callable[[int], None]:
    import supersuit as ss

    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(parallel_env()), 1, base_class="stable_baselines3")
    venv.reset()

    def step(k: int) -> None:  # automatic resets happen inside
        venv.step_async(actions[k % len(actions)])
        venv.step_wait()

    return step


def torchrl_stepper(actions: np.ndarray, group_map=None) -> Callable[[int], None]:
    import torch
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    env = PettingZooWrapper(parallel_env(), group_map=group_map)
    td = env.reset()
    groups = list(env.group_map.items())
    index = {agent: i for i, agent in enumerate(parallel_env().possible_agents)}
    per_group = [
        (group, torch.as_tensor(actions[:, [index[a] for a in agents]])) for group, agents in groups
    ]  # (count, agents of the group, 2)

    def step(k: int) -> None:
        nonlocal td
        for group, acts in per_group:
            td.set((group, "action"), acts[k % len(acts)])
        _, td = env.step_and_maybe_reset(td)

    return step


def gym_view_stepper(actions: np.ndarray, torchrl: bool) -> Callable[[int], None]:
    joint = actions.reshape(len(actions), -1)
    if torchrl:
        import torch
        from torchrl.envs import GymEnv

        env = GymEnv(ENV_ID, scenario=SCENARIO, max_cycles=EPISODE)
        td = env.reset()
        tensors = torch.as_tensor(joint)

        def step(k: int) -> None:
            nonlocal td
            td.set("action", tensors[k % len(tensors)])
            _, td = env.step_and_maybe_reset(td)

        return step
    import gymnasium

    env = gymnasium.make(ENV_ID, scenario=SCENARIO, max_cycles=EPISODE)
    env.reset(seed=0)

    def step(k: int) -> None:
        _, _, terminated, truncated, _ = env.step(joint[k % len(joint)])
        if terminated or truncated:
            env.reset()

    return step


BATCHES = (1, 16)
"""Copies of the batched variants."""


def batched_stepper(actions: np.ndarray, copies: int, torchrl: bool) -> Callable[[int], None]:
    """One call steps ``copies`` env copies (copy e plays action row k + e at call k)."""
    import supply_env

    venv = supply_env.vector_env(scenario=SCENARIO, num_envs=copies, max_cycles=EPISODE)
    rows = np.stack([np.roll(actions, -e, axis=0) for e in range(copies)], axis=1)  # (count, E, N, 2)
    if not torchrl:
        venv.reset(seed=0)
        joint = rows.astype(np.float64)

        def step_bare(k: int) -> None:
            venv.step(joint[k % len(joint)])  # same-step autoreset inside

        return step_bare
    import torch

    from supply_env.envs.torchrl import SupplyCoverageTorchRLEnv

    env = SupplyCoverageTorchRLEnv(venv)
    env.set_seed(0)
    td = env.reset()
    tensors = torch.as_tensor(rows)

    def step(k: int) -> None:
        nonlocal td
        td.set(("robot", "action"), tensors[k % len(tensors)])
        _, td = env.step_and_maybe_reset(td)

    return step


def rllib_stepper(actions: np.ndarray) -> Callable[[int], None]:
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    env = ParallelPettingZooEnv(parallel_env())
    env.reset(seed=0)
    agents = list(env.par_env.possible_agents)
    dicts = [dict(zip(agents, a)) for a in actions]

    def step(k: int) -> None:
        _, _, terminateds, truncateds, _ = env.step(dicts[k % len(dicts)])
        if terminateds["__all__"] or truncateds["__all__"]:
            env.reset()

    return step


def measure(variants: dict[str, Callable[[int], None]], seconds: float, rounds: int) -> dict[str, dict[str, float]]:
    samples: dict[str, list[tuple[float, float]]] = {name: [] for name in variants}
    for step in variants.values():  # warm-up (numba kernels, torch dispatch)
        timed(step, min(0.5, seconds))
    for _ in range(rounds):
        for name, step in variants.items():
            samples[name].append(timed(step, seconds))
    return {
        name: {"wall": float(np.median([s[0] for s in rows])), "cpu": float(np.median([s[1] for s in rows]))}
        for name, rows in samples.items()
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="length of one measurement")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds (the median is reported)")
    parser.add_argument("--rllib-python", default=None, help="python of a venv with ray[rllib] (the rllib extra)")
    parser.add_argument("--only-rllib", action="store_true", help=argparse.SUPPRESS)  # the RLlib subprocess
    parser.add_argument("--json", default=None, help="also write the results to this file")
    args = parser.parse_args()
    if args.seconds <= 0 or args.rounds < 1:
        parser.error(f"--seconds must be > 0 and --rounds >= 1, got {args.seconds} and {args.rounds}")

    from supply_env.maths.threads import use_torch_friendly_threading

    use_torch_friendly_threading()  # torch and the batched kernels share this process
    robots = len(parallel_env().possible_agents)
    actions = random_joint_actions(256, robots)
    if args.only_rllib:
        results = measure({"bare": bare_stepper(actions), "rllib": rllib_stepper(actions)}, args.seconds, args.rounds)
        print(json.dumps(results))
        return

    variants = {"bare": bare_stepper(actions)}
    missing = []
    try:
        variants["supersuit+sb3"] = supersuit_stepper(actions)
    except ImportError as exc:
        missing.append(f"supersuit ({exc})")
    try:
        from torchrl.envs.utils import MarlGroupMapType

        variants["torchrl"] = torchrl_stepper(actions)
        variants["torchrl per-agent groups"] = torchrl_stepper(actions, MarlGroupMapType.ONE_GROUP_PER_AGENT)
        variants["gym view"] = gym_view_stepper(actions, torchrl=False)
        variants["torchrl gym view"] = gym_view_stepper(actions, torchrl=True)
        for copies in BATCHES:
            variants[f"batched E={copies}"] = batched_stepper(actions, copies, torchrl=False)
            variants[f"torchrl native E={copies}"] = batched_stepper(actions, copies, torchrl=True)
    except ImportError as exc:
        missing.append(f"torchrl ({exc})")
    results = {"main venv": measure(variants, args.seconds, args.rounds)}
    for name, r in results["main venv"].items():  # env steps: a batched call steps E copies
        if "E=" in name:
            copies = int(name.rsplit("E=", 1)[1])
            r["wall"], r["cpu"] = r["wall"] * copies, r["cpu"] * copies
    if args.rllib_python:
        run = subprocess.run(
            [args.rllib_python, __file__, "--only-rllib", "--seconds", str(args.seconds), "--rounds", str(args.rounds)],
            capture_output=True,
            text=True,
        )
        if run.returncode != 0:
            sys.exit(f"the RLlib measurement failed:\n{run.stderr[-3000:]}")
        results["rllib venv"] = json.loads(run.stdout.strip().splitlines()[-1])
    else:
        missing.append("rllib (pass --rllib-python)")

    print(
        f"{ENV_ID} on one draw (seed 0): {robots} robots, M = {SCENARIO.num_demands} demands, episodes of "
        f"{EPISODE} steps; {platform.processor() or platform.machine()}"
    )
    print(f"{args.rounds} rounds of {args.seconds:g} s, medians; env steps per second (every robot acts once)\n")
    print("| client | steps/s (wall) | steps/s (CPU) | x bare (wall) | x bare (CPU) |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for venv, rows in results.items():
        ref = rows["bare"]
        for name, r in rows.items():
            label = name if venv == "main venv" else f"{name} ({venv})"
            print(
                f"| {label} | {r['wall']:.1f} | {r['cpu']:.1f} | {r['wall'] / ref['wall']:.2f} | {r['cpu'] / ref['cpu']:.2f} |"
            )
    for m in missing:
        print(f"\nnot measured: {m}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
