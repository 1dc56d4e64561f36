"""Environment throughput against MPE2's simple_spread, QPPolicy step cost, frame time.

Measures, in one run so the numbers share the machine's state:

- steps per second of `supply_env.parallel_env` with random actions on paper scenario 1 with
  N = 10 robots (a fixed draw of Table I's distributions) and on paper scenario 2 (a fixed
  draw; its M is printed), at the env's default quadrature accuracy and at `evaluate`'s own
  (more accurate) default;
- the same for PettingZoo's best-known comparable environment, MPE2 ``simple_spread_v3`` with
  N = 10 agents and continuous actions (``pip install supply_env[bench]``), and the ratio;
- the cost of one `QPPolicy` call (the paper's controller, with derivatives) at both accuracies;
- the median time of an ``rgb_array`` frame.

Random actions are drawn beforehand, so action sampling is not timed in either env. The
environments are measured in alternating rounds (ours, MPE2, ours, ...), and the reported
rate is the median over rounds, both in wall time and in this process's CPU time (on a
shared machine the CPU time is the steadier figure).

    python benchmarks/bench_env.py [--seconds 2] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from supply_env.envs.parallel import ENV_TAU, parallel_env
from supply_env.maths.quadrature import EVALUATE_TAU
from supply_env.policies.scripted import QPPolicy
from supply_env.problem import scenarios


def paper1_with_ten_robots():
    """The first seed of paper scenario 1 that draws N = 10 (Table I's distributions)."""
    seed = next(s for s in range(1000) if scenarios.paper(1, seed=s).num_robots == 10)
    return scenarios.paper(1, seed=seed), seed


def rate(env, actions, seconds: float) -> tuple[float, float]:
    """(steps per wall second, steps per CPU second) of ``env.step`` over ``actions``."""
    env.reset(seed=0)
    steps, wall, cpu = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - wall < seconds:
        env.step(actions[steps % len(actions)])
        steps += 1
        if not env.agents:
            env.reset()
    return steps / (time.perf_counter() - wall), steps / (time.process_time() - cpu)


def random_actions(env, count: int, seed: int = 0) -> list[dict]:
    env.reset(seed=0)
    rng = np.random.default_rng(seed)
    return [
        {
            a: rng.uniform(env.action_space(a).low, env.action_space(a).high).astype(env.action_space(a).dtype)
            for a in env.agents
        }
        for _ in range(count)
    ]


def median_time(fn, repeats: int) -> tuple[float, float]:
    """Median (wall, CPU) seconds of ``fn()``."""
    wall, cpu = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    return float(np.median(wall)), float(np.median(cpu))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="length of one measurement")
    parser.add_argument("--rounds", type=int, default=5, help="alternating measurement rounds")
    parser.add_argument("--json", help="also write the results to this file")
    args = parser.parse_args()

    from mpe2 import simple_spread_v3

    sc1, seed1 = paper1_with_ten_robots()
    sc2 = scenarios.paper(2, seed=0)
    envs = {
        f"paper1 N=10 (seed {seed1}), env tau={ENV_TAU:g}": parallel_env(scenario=sc1, max_cycles=None),
        f"paper2 M={sc2.num_demands} (seed 0), env tau={ENV_TAU:g}": parallel_env(scenario=sc2, max_cycles=None),
        f"paper1 N=10, evaluate's tau={EVALUATE_TAU:g}": parallel_env(scenario=sc1, max_cycles=None, tau=None),
        "MPE2 simple_spread_v3 N=10 continuous": simple_spread_v3.parallel_env(
            N=10, continuous_actions=True, max_cycles=10**9
        ),
    }
    actions = {name: random_actions(env, 64) for name, env in envs.items()}
    samples = {name: [] for name in envs}
    for _ in range(args.rounds):
        for name, env in envs.items():
            samples[name].append(rate(env, actions[name], args.seconds))
    results = {
        name: (float(np.median([s[0] for s in v])), float(np.median([s[1] for s in v]))) for name, v in samples.items()
    }
    mpe = results["MPE2 simple_spread_v3 N=10 continuous"]

    print(f"python {platform.python_version()}, {args.rounds} rounds x {args.seconds:g} s, random actions")
    print(f"{'environment':48s} {'steps/s wall':>13s} {'steps/s CPU':>12s} {'vs MPE2 (CPU)':>14s}")
    for name, (wall, cpu) in results.items():
        print(f"{name:48s} {wall:13.1f} {cpu:12.1f} {cpu / mpe[1]:13.2f}x")

    extra = {}
    for label, tau in ((f"tau={ENV_TAU:g}", ENV_TAU), (f"evaluate's tau={EVALUATE_TAU:g}", None)):
        env = parallel_env(scenario=sc1, tau=ENV_TAU)
        env.reset(seed=0)
        policy = QPPolicy(env, tau=tau)
        for _ in range(3):
            env.step(policy(None))  # leave the initial configuration
        extra[f"QPPolicy call, paper1 N=10, {label}"] = median_time(lambda: policy(None), 10)

    for name in ("paper1", "paper2", "hardware1"):
        env = parallel_env(scenario=name, render_mode="rgb_array")
        env.reset(seed=0)
        env.render()
        rng = np.random.default_rng(0)

        def frame():
            env.render()

        times = []
        for _ in range(10):
            env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
            times.append(median_time(frame, 1))
        extra[f"rgb_array frame, {name}"] = (
            float(np.median([t[0] for t in times])),
            float(np.median([t[1] for t in times])),
        )
    print(f"\n{'call':48s} {'ms wall':>13s} {'ms CPU':>12s}")
    for name, (wall, cpu) in extra.items():
        print(f"{name:48s} {1e3 * wall:13.1f} {1e3 * cpu:12.1f}")

    if args.json:
        with open(args.json, "w") as fh:
            json.dump(
                {
                    "steps_per_second": results,
                    "seconds_per_call": extra,
                    "rounds": args.rounds,
                    "seconds": args.seconds,
                },
                fh,
                indent=2,
            )


if __name__ == "__main__":
    main()
