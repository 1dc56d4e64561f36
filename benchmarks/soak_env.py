"""Soak test of the PettingZoo env: many steps with random actions over random scenarios.

Not a unit test: an overnight-style run that reports what a long training job would hit.

Each episode picks a family uniformly from ``paper1``, ``paper2``, ``hardware1`` and
``hardware2``, resets that family's env (one persistent env per family, as a training loop
keeps its envs) with a fresh seed from the run's generator -- so paper scenarios draw a new
team / new demands every episode -- and runs a random length of 50 ... 1000 steps with one of
four random action styles:

* ``uniform``: each action uniform in the box [-1, 1]^2 (corners outside the unit disk);
* ``huge``: the same times 1e6 (scaled back onto the disk by the env);
* ``push``: one fixed direction for the whole team plus noise, driving robots into a wall or
  a corner, where the boundary projection makes them coincide exactly (degenerate cells);
* ``still``: zero actions with occasional bursts.

After every step it counts non-finite entries in observations, rewards, infos and the global
state, robots outside the region, and exceptions (an exception is recorded with its seed
and family, and the episode is restarted). Resident memory (RSS from /proc) is sampled
every 1000 steps; growth is measured from the end of the warm-up (the first 10 % of the
steps) to the end, and also as the largest sample after warm-up.

    python benchmarks/soak_env.py [--steps 100000] [--seed 0] [--tau 30] [--out soak.json]

``--tau`` is the env's quadrature accuracy (default: the env's own default, 8); a coarser
value runs several times faster and goes through the same code paths.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import time
import traceback

import numpy as np
from tqdm import tqdm

import supply_env
from supply_env.envs.parallel import ENV_TAU

FAMILIES = ("paper1", "paper2", "hardware1", "hardware2")
STYLES = ("uniform", "huge", "push", "still")
_PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_bytes() -> int:
    """Current resident set size of this process (Linux /proc; ru_maxrss elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * _PAGE
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _actions(style: str, agents, rng: np.random.Generator, direction: np.ndarray) -> dict:
    n = len(agents)
    if style == "uniform":
        a = rng.uniform(-1.0, 1.0, (n, 2))
    elif style == "huge":
        a = 1e6 * rng.uniform(-1.0, 1.0, (n, 2))
    elif style == "push":
        a = direction + 0.2 * rng.uniform(-1.0, 1.0, (n, 2))
    else:
        a = np.zeros((n, 2)) if rng.random() < 0.9 else rng.uniform(-1.0, 1.0, (n, 2))
    return {agent: a[i] for i, agent in enumerate(agents)}


def _non_finite(observations, rewards, infos, state) -> int:
    bad = sum(int(np.count_nonzero(~np.isfinite(o))) for o in observations.values())
    bad += sum(0 if np.isfinite(r) else 1 for r in rewards.values())
    bad += sum(0 if np.isfinite(v) else 1 for info in infos.values() for v in info.values())
    return bad + int(np.count_nonzero(~np.isfinite(state)))


def soak(steps: int, seed: int, tau: float, progress: bool = True) -> dict:
    rng = np.random.default_rng(seed)
    envs = {name: supply_env.parallel_env(scenario=name, tau=tau, max_cycles=None) for name in FAMILIES}
    warmup = max(1, steps // 10)
    counts = dict(steps=0, episodes=0, non_finite=0, exceptions=0, outside=0)
    per_family = dict.fromkeys(FAMILIES, 0)
    per_style = dict.fromkeys(STYLES, 0)
    errors, non_finite_examples = [], []
    log10_cost = [np.inf, -np.inf]
    rss_warm = None
    rss_samples = []
    start = time.perf_counter()
    bar = tqdm(total=steps, unit="step", disable=not progress, smoothing=0.05)
    while counts["steps"] < steps:
        family = FAMILIES[int(rng.integers(len(FAMILIES)))]
        style = STYLES[int(rng.integers(len(STYLES)))]
        episode_seed = int(rng.integers(2**31))
        length = int(rng.integers(50, 1001))
        direction = rng.uniform(-1.0, 1.0, 2)
        env = envs[family]
        counts["episodes"] += 1
        per_style[style] += 1
        try:
            env.reset(seed=episode_seed)
        except Exception as exc:  # noqa: BLE001 -- a soak records every failure
            counts["exceptions"] += 1
            errors.append(
                dict(
                    family=family,
                    seed=episode_seed,
                    step=0,
                    where="reset",
                    error=f"{type(exc).__name__}: {exc}",
                    trace=traceback.format_exc(limit=3),
                )
            )
            continue
        for t in range(length):
            if counts["steps"] >= steps:
                break
            try:
                observations, rewards, _, _, infos = env.step(_actions(style, env.agents, rng, direction))
                state = env.state()
            except Exception as exc:  # noqa: BLE001
                counts["exceptions"] += 1
                errors.append(
                    dict(
                        family=family,
                        seed=episode_seed,
                        style=style,
                        step=t,
                        where="step",
                        error=f"{type(exc).__name__}: {exc}",
                        trace=traceback.format_exc(limit=3),
                    )
                )
                break
            finally:
                counts["steps"] += 1
                per_family[family] += 1
                bar.update(1)
            bad = _non_finite(observations, rewards, infos, state)
            if bad:
                counts["non_finite"] += bad
                if len(non_finite_examples) < 10:
                    non_finite_examples.append(dict(family=family, seed=episode_seed, style=style, step=t, count=bad))
            counts["outside"] += int(np.count_nonzero(~env.scenario.contains(env.positions)))
            cost = float(env.coverage.total_cost)
            if cost > 0:
                log10_cost[0] = min(log10_cost[0], np.log10(cost))
                log10_cost[1] = max(log10_cost[1], np.log10(cost))
            if counts["steps"] == warmup:
                rss_warm = rss_bytes()
            if counts["steps"] % 1000 == 0:
                rss_samples.append(rss_bytes())
                bar.set_postfix(
                    non_finite=counts["non_finite"],
                    exceptions=counts["exceptions"],
                    rss_mb=f"{rss_samples[-1] / 2**20:.0f}",
                )
    bar.close()
    elapsed = time.perf_counter() - start
    rss_end = rss_bytes()
    after = [r for k, r in enumerate(rss_samples) if (k + 1) * 1000 > warmup] or [rss_end]
    rss_warm = rss_warm or rss_end
    return dict(
        steps=counts["steps"],
        episodes=counts["episodes"],
        non_finite_values=counts["non_finite"],
        exceptions=counts["exceptions"],
        robots_outside_region=counts["outside"],
        rss_after_warmup_mb=rss_warm / 2**20,
        rss_end_mb=rss_end / 2**20,
        rss_max_after_warmup_mb=max(after) / 2**20,
        rss_growth_after_warmup=(rss_end - rss_warm) / rss_warm,
        rss_max_growth_after_warmup=(max(after) - rss_warm) / rss_warm,
        warmup_steps=warmup,
        steps_per_family=per_family,
        episodes_per_style=per_style,
        log10_team_cost_range=log10_cost,
        errors=errors[:20],
        non_finite_examples=non_finite_examples,
        seconds=elapsed,
        steps_per_second=counts["steps"] / elapsed,
        tau=tau,
        seed=seed,
        python=platform.python_version(),
        numpy=np.__version__,
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000, help="total env steps (default 100000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the run's generator (default 0)")
    parser.add_argument("--tau", type=float, default=ENV_TAU, help=f"env quadrature accuracy (default {ENV_TAU})")
    parser.add_argument("--out", default=None, help="also write the JSON summary to this file")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    args = parser.parse_args(argv)
    summary = soak(args.steps, args.seed, args.tau, progress=not args.no_progress)
    text = json.dumps(summary, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    ok = (
        summary["non_finite_values"] == 0
        and summary["exceptions"] == 0
        and summary["robots_outside_region"] == 0
        and summary["rss_growth_after_warmup"] < 0.10
    )
    print("PASS" if ok else "FAIL", "(0 non-finite, 0 exceptions, 0 outside, RSS growth < 10 % after warm-up)")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
