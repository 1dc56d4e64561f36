"""Soak test of the vector env: a million copy-steps through autoresets, mixing families.

Not a unit test: it reports what a long batched training job would hit.

Three vector envs of E copies each are stepped in turn, as a trainer with several env groups
keeps them: paper scenario 1, paper scenario 2, and paper scenario 2 with supplies delivered
(`supply_env.control.delivery`, ``delivery=True``). ``max_cycles`` is small, so copies end
their episodes and are reset in the same step (autoreset) thousands of times, each drawing a
new team, new demands and new supplies from its generator. Actions are uniform in [-1, 1]^2,
with one step in ten scaled by 1e6 (the env scales them back onto the disk).

After every step it counts non-finite entries in observations, rewards, the final
observations of ended copies and the numeric info arrays, and exceptions (recorded with the
family and step; the env is reset and the run goes on). Resident memory is VmRSS from
``/proc/self/status`` (no psutil), read after the warm-up (the first 5 % of the steps, when
numba's compiled kernels and the first allocations are in place) and at the end.

    NUMBA_NUM_THREADS=1 python benchmarks/soak_vector.py [--copy-steps 1000000] [--num-envs 64]
        [--max-cycles 25] [--seed 0] [--out soak_vector.json]

With ``--out`` the figures so far are rewritten every 100 rounds, so a run stopped early
leaves a partial report (``"finished": false``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import traceback
from typing import Any

import numpy as np

import supply_env

#: (label, vector_env keyword arguments) of the env groups stepped in turn.
GROUPS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("paper1", {"scenario": "paper1"}),
    ("paper2", {"scenario": "paper2"}),
    ("paper2+delivery", {"scenario": "paper2", "delivery": True}),
)


def vm_rss_bytes() -> int:
    """This process's resident set size from ``/proc/self/status`` (VmRSS, in kB there)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("/proc/self/status has no VmRSS line")


def _non_finite(observations: np.ndarray, rewards: np.ndarray, info: dict[str, Any]) -> int:
    bad = int(np.count_nonzero(~np.isfinite(observations))) + int(np.count_nonzero(~np.isfinite(rewards)))
    for key, value in info.items():
        if key == "final_info" or key.startswith("_"):
            continue
        array = np.asarray(value)
        if array.dtype.kind == "f":
            bad += int(np.count_nonzero(~np.isfinite(array)))
    final = info.get("final_obs")
    if final is not None and "_final_obs" in info:
        ended = np.asarray(info["_final_obs"], dtype=bool)
        bad += int(np.count_nonzero(~np.isfinite(np.asarray(final)[ended])))
    return bad


def soak(
    copy_steps: int, num_envs: int, max_cycles: int, seed: int, out: str | None = None, report_every: int = 100
) -> dict[str, Any]:
    """Run ``copy_steps`` copy-steps over `GROUPS` and return the figures as a dict; with
    ``out``, the figures so far are also written there every ``report_every`` rounds (a run
    stopped early still leaves its partial figures, marked ``"finished": false``)."""
    rng = np.random.default_rng(seed)
    envs = [
        supply_env.vector_env(num_envs=num_envs, max_cycles=max_cycles, num_threads=1, **kwargs) for _, kwargs in GROUPS
    ]
    for g, env in enumerate(envs):
        env.reset(seed=[seed * 1_000_003 + 1000 * g + e for e in range(num_envs)])
    rounds = -(-copy_steps // (num_envs * len(envs)))
    warmup = max(1, rounds // 20)
    non_finite = {label: 0 for label, _ in GROUPS}
    episodes = {label: 0 for label, _ in GROUPS}
    exceptions: list[dict[str, Any]] = []
    rss_start = rss_peak = 0
    done = 0
    t0 = time.perf_counter()
    for r in range(rounds):
        if r == warmup:
            rss_start = rss_peak = vm_rss_bytes()
        for g, env in enumerate(envs):
            label = GROUPS[g][0]
            actions = rng.uniform(-1.0, 1.0, (num_envs, env.num_agents, 2))
            if rng.random() < 0.1:
                actions *= 1e6
            try:
                observations, rewards, terminations, truncations, info = env.step(actions)
            except Exception as error:  # a soak records every failure and goes on
                exceptions.append({"group": label, "round": r, "error": "".join(traceback.format_exception(error))})
                env.reset(seed=int(rng.integers(2**31)))
                continue
            non_finite[label] += _non_finite(observations, rewards, info)
            episodes[label] += int(np.count_nonzero(terminations[:, 0] | truncations[:, 0]))
            done += num_envs
        if r > warmup and r % 100 == 0:
            rss_peak = max(rss_peak, vm_rss_bytes())
        if out is not None and r > warmup and r % report_every == 0:
            _write(out, _figures(locals(), finished=False))
    result = _figures(locals(), finished=True)
    if out is not None:
        _write(out, result)
    return result


def _write(path: str, figures: dict[str, Any]) -> None:
    with open(path + ".tmp", "w") as f:
        f.write(json.dumps(figures, indent=2) + "\n")
    os.replace(path + ".tmp", path)


def _figures(run: dict[str, Any], finished: bool) -> dict[str, Any]:
    """The report of `soak` from its local variables ``run`` (at the end or part-way)."""
    done, num_envs, non_finite, episodes = run["done"], run["num_envs"], run["non_finite"], run["episodes"]
    seconds = time.perf_counter() - run["t0"]
    rss_start = run["rss_start"]
    rss_end = vm_rss_bytes()
    rss_peak = max(run["rss_peak"], rss_end)
    return {
        "finished": finished,
        "copy_steps": done,
        "num_envs": num_envs,
        "max_cycles": run["max_cycles"],
        "seed": run["seed"],
        "groups": [label for label, _ in GROUPS],
        "episodes_ended": episodes,
        "non_finite": non_finite,
        "non_finite_total": sum(non_finite.values()),
        "exceptions": run["exceptions"],
        "rss_start_bytes": rss_start,
        "rss_end_bytes": rss_end,
        "rss_peak_bytes": rss_peak,
        "rss_growth_percent": 100.0 * (rss_end - rss_start) / rss_start,
        "seconds": seconds,
        "copy_steps_per_second": done / seconds,
        "python": platform.python_version(),
        "supply_env": supply_env.__version__,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--copy-steps", type=int, default=1_000_000)
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--max-cycles", type=int, default=25)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="write the figures here as JSON")
    args = parser.parse_args()
    result = soak(args.copy_steps, args.num_envs, args.max_cycles, args.seed, args.out)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
