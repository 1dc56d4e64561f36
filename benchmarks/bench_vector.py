"""Throughput of the batched env against looped ParallelEnvs, VMAS and MPE2; memory per copy.

For E in ``--batch`` (default 1, 4, 16, 64, 256), on paper scenarios 1 and 2, at the env's
default quadrature accuracy (`envs.config.ENV_TAU`) and the training accuracy (tau = 32,
``training/hyperparams/ppo.yml``), measures in one run:

- ``vector``: `supply_env.vector_env` with E copies (one compiled coverage call per step);
- ``looped``: E fixed-roster `SupplyCoverageParallelEnv` objects stepped in a Python loop
  (what a vector wrapper around the ParallelEnv does);
- VMAS ``simple_spread`` with N = 10 agents and E vectorised copies on the CPU (torch), the
  reference for batched multi-agent envs, and MPE2 ``simple_spread_v3`` (N = 10, one env);
- resident memory per extra copy of the vector env (and of a looped ParallelEnv), from child
  processes that build E = 1 and E = 256 copies and step them.

Every group of measurements (VMAS at one E; supply_env at one E; MPE2) runs in its own child
process: in a process where numba's OpenMP threading layer had run parallel loops, torch (and
so VMAS) was measured 10-80x slower, so the two never share a process here.

Rates: env-steps/s = E x steps / wall second (one env-step is one copy advancing once),
agent-steps/s = robots present x steps / wall second. Random actions, drawn beforehand.
Episodes are 500 steps (autoreset included in the timing once per 500 steps). Each cell is
the median of ``--rounds`` measurements of at least ``--seconds`` (and at least 2 steps), with
every cell measured once per round (interleaved), so the ratios share the machine's state.
Ratios are of env-steps per CPU second of this process (the steadier figure on a shared
machine); with ``--threads 1`` (numba and torch) that is the work each env needs per step.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_vector.py [--seconds 2] [--rounds 1] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import numba
import numpy as np
from tqdm import tqdm

import supply_env
from supply_env.envs.parallel import ENV_TAU, SupplyCoverageParallelEnv

TAUS = {"env default": ENV_TAU, "training": 32.0}


def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def timed(step, seconds: float, min_steps: int = 2) -> tuple[int, float, float]:
    """(steps, wall seconds, CPU seconds of this process) of calling ``step(k)`` for k = 0, 1,
    ... for at least ``seconds`` of wall time."""
    steps, start, cpu = 0, time.perf_counter(), time.process_time()
    while steps < min_steps or time.perf_counter() - start < seconds:
        step(steps)
        steps += 1
    return steps, time.perf_counter() - start, time.process_time() - cpu


def _rates(count: int, agents: int, steps: int, wall: float, cpu: float) -> tuple[float, float, float]:
    """(env-steps per wall s, agent-steps per wall s, env-steps per CPU s)."""
    return count * steps / wall, agents / wall, count * steps / cpu


def vector_rate(scenario: str, tau: float, num_envs: int, seconds: float, threads: int):
    """`_rates` of the vector env."""
    venv = supply_env.vector_env(scenario=scenario, num_envs=num_envs, tau=tau, num_threads=threads)
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, size=(8, num_envs, venv.num_agents, 2))
    venv.step(actions[0])  # warm-up (compilation is cached on disk, this is the first call's setup)
    agents = [0]

    def step(k):
        venv.step(actions[k % len(actions)])
        agents[0] += int(venv.present.sum())

    return _rates_of(num_envs, agents, step, seconds)


def _rates_of(count: int, agents: list, step, seconds: float) -> tuple[float, float, float]:
    steps, wall, cpu = timed(step, seconds)
    return _rates(count, agents[0], steps, wall, cpu)


def looped_rate(scenario: str, tau: float, num_envs: int, seconds: float):
    """`_rates` of E fixed-roster ParallelEnvs stepped in a Python loop."""
    envs = [SupplyCoverageParallelEnv(scenario=scenario, tau=tau, roster="fixed") for _ in range(num_envs)]
    for e, env in enumerate(envs):
        env.reset(seed=e)
    agents = envs[0].possible_agents
    rng = np.random.default_rng(0)
    actions = [[dict(zip(agents, rng.uniform(-1.0, 1.0, size=(len(agents), 2)))) for _ in envs] for _ in range(8)]
    count = [0]

    def step(k):
        for env, action in zip(envs, actions[k % len(actions)]):
            env.step(action)
            count[0] += env.positions.shape[0]
            if not env.agents:
                env.reset()

    return _rates_of(num_envs, count, step, seconds)


def vmas_rate(num_envs: int, seconds: float):
    """`_rates` of VMAS simple_spread, N = 10, on the CPU (torch's thread count as set)."""
    import torch
    import vmas

    env = vmas.make_env("simple_spread", num_envs=num_envs, device="cpu", continuous_actions=True, n_agents=10, seed=0)
    env.reset()
    gen = torch.Generator().manual_seed(0)
    actions = [[2.0 * torch.rand(num_envs, 2, generator=gen) - 1.0 for _ in range(10)] for _ in range(8)]

    def step(k):
        env.step(actions[k % len(actions)])

    env.step(actions[0])
    steps, wall, cpu = timed(step, seconds)
    return _rates(num_envs, 10 * num_envs * steps, steps, wall, cpu)


def mpe2_rate(seconds: float):
    """`_rates` of one MPE2 simple_spread_v3, N = 10, continuous."""
    from mpe2 import simple_spread_v3

    env = simple_spread_v3.parallel_env(N=10, continuous_actions=True, max_cycles=500)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [{a: rng.uniform(0.0, 1.0, 5).astype(np.float32) for a in env.possible_agents} for _ in range(8)]

    def step(k):
        env.step(actions[k % len(actions)])
        if not env.agents:
            env.reset()

    steps, wall, cpu = timed(step, seconds)
    return _rates(1, 10 * steps, steps, wall, cpu)


def memory_child(kind: str, scenario: str, num_envs: int) -> None:
    """Print the resident MB after building ``num_envs`` copies and stepping them 20 times."""
    rng = np.random.default_rng(0)
    if kind == "vector":
        venv = supply_env.vector_env(scenario=scenario, num_envs=num_envs)
        venv.reset(seed=0)
        for _ in range(20):
            venv.step(rng.uniform(-1, 1, size=(num_envs, venv.num_agents, 2)))
    else:
        envs = [SupplyCoverageParallelEnv(scenario=scenario, roster="fixed") for _ in range(num_envs)]
        for e, env in enumerate(envs):
            env.reset(seed=e)
        for _ in range(20):
            for env in envs:
                env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
                if not env.agents:
                    env.reset()
    print(json.dumps({"rss_mb": _rss_mb()}))


def memory_per_copy(kind: str, scenario: str, small: int, large: int) -> float:
    """Resident MB per extra copy: (RSS at ``large`` copies - RSS at ``small``) / (large - small)."""
    rss = []
    for count in (small, large):
        out = subprocess.run(
            [sys.executable, __file__, "--memory-child", kind, scenario, str(count)],
            check=True,
            capture_output=True,
            text=True,
            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
        )
        rss.append(json.loads(out.stdout.strip().splitlines()[-1])["rss_mb"])
    return (rss[1] - rss[0]) / (large - small), rss


def cell_child(kind: str, num_envs: int, args) -> None:
    """Measure one group of cells and print them as JSON rows (run in a child process)."""
    rows = []
    if kind == "vmas":
        import torch

        if args.threads is not None:
            torch.set_num_threads(args.threads)
        rows.append(("VMAS simple_spread N=10", "-", num_envs, "vmas", *vmas_rate(num_envs, args.seconds)))
    elif kind == "mpe2":
        rows.append(("MPE2 simple_spread_v3 N=10", "-", 1, "single env", *mpe2_rate(args.seconds)))
    else:
        for scenario in args.scenarios:
            for label, tau in TAUS.items():
                name = f"{tau:g} ({label})"
                rows.append(
                    (
                        scenario,
                        name,
                        num_envs,
                        "vector",
                        *vector_rate(scenario, tau, num_envs, args.seconds, args.threads),
                    )
                )
                rows.append((scenario, name, num_envs, "looped", *looped_rate(scenario, tau, num_envs, args.seconds)))
    print(json.dumps(rows))


def _child(argv: list[str]) -> list:
    out = subprocess.run(
        [sys.executable, __file__, *argv],
        check=True,
        capture_output=True,
        text=True,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="least wall time of one measurement")
    parser.add_argument("--rounds", type=int, default=1, help="measurements per cell, interleaved (median)")
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 4, 16, 64, 256], help="values of E")
    parser.add_argument("--scenarios", nargs="+", default=["paper1", "paper2"])
    parser.add_argument("--threads", type=int, default=None, help="numba and torch threads (default: theirs)")
    parser.add_argument("--json", help="also write the results to this file")
    parser.add_argument("--memory-child", nargs=3, metavar=("KIND", "SCENARIO", "E"), help=argparse.SUPPRESS)
    parser.add_argument("--cell-child", nargs=2, metavar=("KIND", "E"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_child:
        kind, scenario, count = args.memory_child
        memory_child(kind, scenario, int(count))
        return
    if args.cell_child:
        cell_child(args.cell_child[0], int(args.cell_child[1]), args)
        return

    import torch

    threads = args.threads or numba.config.NUMBA_NUM_THREADS
    torch_threads = args.threads or torch.get_num_threads()
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__} "
        f"({threads} threads), torch {torch.__version__} ({torch_threads} threads); "
        f"{os.cpu_count()} CPUs; load average {os.getloadavg()[0]:.1f} at the start; "
        f"{args.rounds} round(s) of >= {args.seconds:g} s; random actions"
    )
    # Each group runs in its own child process: torch (VMAS) in a process where numba's OpenMP
    # threading layer has run parallel loops was measured 10-80x slower, so they never share one.
    common = ["--seconds", str(args.seconds), "--scenarios", *args.scenarios]
    if args.threads is not None:
        common += ["--threads", str(args.threads)]
    groups = [(kind, e) for e in args.batch for kind in ("vmas", "supply")] + [("mpe2", 1)]
    samples: dict = {}
    for _ in tqdm(range(args.rounds), desc="rounds"):  # interleaved: every group once per round
        for kind, e in tqdm(groups, desc="groups", leave=False):
            for row in _child(["--cell-child", kind, str(e), *common]):
                samples.setdefault(tuple(row[:4]), []).append(row[4:])
    rows = [(*key, *(float(np.median([s[i] for s in v])) for i in range(3))) for key, v in samples.items()]
    vmas = {r[2]: r for r in rows if r[3] == "vmas"}
    looped = {(r[0], r[1], r[2]): r for r in rows if r[3] == "looped"}
    print(
        f"\n{'env':28s} {'tau':>18s} {'E':>4s} {'how':>10s} {'env-steps/s':>12s} {'agent-steps/s':>14s}"
        f" {'env-steps/CPU-s':>16s} {'vs VMAS':>8s} {'vs looped':>10s}"
    )
    for name, tau, e, how, env_rate, agent_rate, cpu_rate in rows:
        vs_vmas = f"{cpu_rate / vmas[e][6]:7.2f}x" if e in vmas else ""
        base = looped.get((name, tau, e))
        vs_loop = f"{cpu_rate / base[6]:9.2f}x" if how == "vector" and base else ""
        print(
            f"{name:28s} {tau:>18s} {e:4d} {how:>10s} {env_rate:12.1f} {agent_rate:14.1f} {cpu_rate:16.1f}"
            f" {vs_vmas:>8s} {vs_loop:>10s}"
        )
    print("(ratios: env-steps per CPU second of the measuring process; wall rates in the first two columns)")

    memory = {}
    small, large = 1, max(args.batch)
    for kind in ("vector", "looped"):
        for scenario in args.scenarios:
            memory[(kind, scenario)] = memory_per_copy(kind, scenario, small, large)
    print(f"\nresident memory per extra copy (RSS at E = {large} minus E = {small}, after 20 steps, child processes)")
    for (kind, scenario), (per_copy, rss) in memory.items():
        print(f"{kind:8s} {scenario:8s} {1024 * per_copy:8.1f} kB per copy   (RSS {rss[0]:.1f} -> {rss[1]:.1f} MB)")
    print(f"load average {os.getloadavg()[0]:.1f} at the end")

    if args.json:
        with open(args.json, "w") as fh:
            json.dump(
                {
                    "columns": [
                        "env",
                        "tau",
                        "E",
                        "how",
                        "env_steps_per_s",
                        "agent_steps_per_s",
                        "env_steps_per_cpu_s",
                    ],
                    "rows": rows,
                    "memory_mb_per_copy": {f"{k} {s}": v[0] for (k, s), v in memory.items()},
                    "args": vars(args),
                },
                fh,
                indent=2,
            )


if __name__ == "__main__":
    main()
