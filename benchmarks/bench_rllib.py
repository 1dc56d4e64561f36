"""Sampling throughput of the RLlib backend with 1 and 2 env runners, against the bare env.

What ``supply-env train --backend rllib`` scales out: env runners (Ray actors) stepping env
copies with the shared policy. Measured on the training configuration of a scenario
(``training/hyperparams/ppo.yml``; paper1: teams of 5..15 robots, tau = 32, episodes of 250
steps), with the env wrapper the backend uses (``training/rllib_env.py``: the team's robots are
the agents):

- ``bare``: that wrapper stepped in this process with actions drawn beforehand (the reference
  of every ratio: the env alone, no policy, no RLlib);
- ``rllib, R runner(s)``: R remote env runners of one RLlib PPO algorithm sampling at once
  (``EnvRunner.sample``: policy forward pass, connectors, episode bookkeeping included), R = 1
  and 2 by default. One env step is every robot of the team acting once; agent steps count
  the robots.

Besides wall-clock rates, each variant's env steps per CPU second of the sampling process
(each runner's own ``process_time``): a runner that waits for a core does not spend CPU time,
so this figure separates the cost of sampling from the contention of a busy machine.

The variants are measured in alternating rounds and each figure is the median over rounds;
the ratio of a round is against the bare figure of the same round. The runners' first sample
(kernel loading, torch start-up) is not timed. An env runner needs a CPU of the cluster: on a
machine with fewer free cores than runners the R = 2 figure measures contention, not scaling.

    python benchmarks/bench_rllib.py [--seconds 5] [--rounds 3] [--runners 1 2] [--scenario paper1]

Runs in the RLlib venv (``.ci/run``; ``pip install -e '.[rllib]'``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")  # the kernels and torch in one process


def bare_rate(env, seconds: float, rng: np.random.Generator) -> tuple[float, float, float]:
    """(env steps/s, agent steps/s, env steps per CPU second) of the wrapper stepped with
    pre-drawn actions."""
    actions = rng.uniform(-1, 1, size=(4096, len(env.possible_agents), 2)).astype(np.float32)
    env_steps = agent_steps = 0
    observations, _ = env.reset()
    start, cpu = time.perf_counter(), time.process_time()
    while time.perf_counter() - start < seconds:
        act = actions[env_steps % len(actions)]
        observations, _, _, truncated, _ = env.step({a: act[i] for i, a in enumerate(observations)})
        env_steps += 1
        agent_steps += len(observations)
        if truncated.get("__all__"):
            observations, _ = env.reset()
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return env_steps / wall, agent_steps / wall, env_steps / cpu


def rllib_rate(algo, runners: int, env_steps_each: int) -> tuple[float, float, float]:
    """(env steps/s, agent steps/s, env steps per CPU second of a runner) of ``runners`` remote
    env runners sampling at once. The last figure is each runner's own process time: it does
    not count the time a runner waited for a core, so it stays the same when runners are added
    and only the machine's free cores are short."""

    def sample(runner):
        cpu = time.process_time()
        episodes = runner.sample(num_timesteps=env_steps_each)
        cpu = time.process_time() - cpu
        return sum(e.env_steps() for e in episodes), sum(e.agent_steps() for e in episodes), cpu

    start = time.perf_counter()
    counts = algo.env_runner_group.foreach_env_runner(
        sample, remote_worker_ids=list(range(1, runners + 1)), local_env_runner=False
    )
    wall = time.perf_counter() - start
    per_cpu = sum(c[0] for c in counts) / sum(c[2] for c in counts)
    return sum(c[0] for c in counts) / wall, sum(c[1] for c in counts) / wall, per_cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--scenario", default="paper1", help="scenario whose ppo.yml training settings are used")
    parser.add_argument("--seconds", type=float, default=5.0, help="length of one measurement (about)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds (the median is reported)")
    parser.add_argument("--runners", type=int, nargs="+", default=[1, 2], help="env runner counts to measure")
    parser.add_argument("--json", default=None, help="also write the results to this file")
    args = parser.parse_args()

    import ray
    from ray.tune.registry import register_env
    from supply_env.training.config import TrainConfig, load_hyperparams
    from supply_env.training.rllib_backend import ENV_NAME, env_config, rllib_ppo_config, slots_of
    from supply_env.training.rllib_env import SupplyMultiAgentEnv

    cfg = TrainConfig(**(load_hyperparams(args.scenario) | {"bc_teacher": None, "num_env_runners": max(args.runners)}))
    env = SupplyMultiAgentEnv(env_config(cfg))
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    ray.init(
        num_cpus=max(max(args.runners), os.cpu_count() or 1),
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"NUMBA_THREADING_LAYER": "workqueue", "OPENBLAS_NUM_THREADS": "1"}},
    )
    register_env(ENV_NAME, SupplyMultiAgentEnv)
    algo = rllib_ppo_config(cfg, slots_of(cfg)).build_algo()
    try:
        first = bare_rate(env, args.seconds, rng)[0]
        rllib_rate(algo, max(args.runners), 50)  # warm-up: kernels loaded, torch started in every runner
        results: dict[str, list[tuple[float, ...]]] = {}
        for _ in range(args.rounds):
            bare = bare_rate(env, args.seconds, rng)
            results.setdefault("bare", []).append((*bare, 1.0, 1.0, 1.0))
            for runners in args.runners:
                # each runner samples about `seconds` of the bare env's steps (its own speed decides the time)
                rate = rllib_rate(algo, runners, max(int(first * args.seconds), 10))
                results.setdefault(f"rllib, {runners} runner(s)", []).append(
                    (*rate, rate[0] / bare[0], rate[1] / bare[1], rate[2] / bare[2])
                )
    finally:
        algo.stop()
        ray.shutdown()
        env.close()

    print(
        f"{args.scenario} (ppo.yml training settings: max_cycles {cfg.max_cycles}, env_kwargs {cfg.env_kwargs}); "
        f"{args.rounds} rounds of about {args.seconds:g} s; {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores"
    )
    print()
    print(
        "| variant | env steps/s | agent steps/s | env steps per CPU s (per runner) "
        "| env steps vs bare | agent steps vs bare | per CPU s vs bare |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    summary = {}
    for name, rows in results.items():
        med = np.median(np.array(rows), axis=0)
        keys = ("env_steps_per_s", "agent_steps_per_s", "env_steps_per_cpu_s", "env_ratio", "agent_ratio", "cpu_ratio")
        summary[name] = dict(zip(keys, map(float, med)))
        print(f"| {name} | {med[0]:.1f} | {med[1]:.1f} | {med[2]:.1f} | {med[3]:.2f} | {med[4]:.2f} | {med[5]:.2f} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "results": summary, "rounds": results}, fh, indent=2)


if __name__ == "__main__":
    main()
