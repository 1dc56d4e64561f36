"""The delivery variant (beyond the paper): how fast each scripted policy meets all demand.

``supply-env reproduce --parts delivery`` runs, for each scenario (Table I scenarios 1 and 2
through the registered ids ``supply_env/SupplyDeliveryPaper1-v0`` and ``...Paper2-v0``, or the
``--scenario`` file), ``--trials`` seeded episodes (episode ``t`` is reset with ``seed + t``) of
``--steps`` steps for each of the policies QP, QP-hidden, Lloyd and random, all at the env's
quadrature ``--tau``. An episode ends early (termination) once every demand is met.

Outputs in ``--out``: ``delivery_episodes.csv`` (one row per policy and episode),
``delivery_remaining.npz`` (the demand left at every step of every episode) and
``delivery_remaining.png`` (median fraction of the initial demand left over time, with the
quartile band), plus the table `markdown` returns (also in ``summary.md``).
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

if TYPE_CHECKING:
    from supply_env.envs.parallel import SupplyCoverageParallelEnv

__all__ = ["POLICIES", "EpisodeSpec", "run_episode", "run_delivery", "markdown", "remaining_figure"]

#: Policies of the table, in its order.
POLICIES = ("qp", "qp-hidden", "lloyd", "random")

#: Registered delivery ids of the paper's scenarios.
PAPER_IDS = {1: "supply_env/SupplyDeliveryPaper1-v0", 2: "supply_env/SupplyDeliveryPaper2-v0"}


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: scenario (1, 2 or a scenario file's path), policy, reset seed, horizon, tau."""

    scenario: int | str
    policy: str
    seed: int
    steps: int
    tau: float | None


def _make_env(spec: EpisodeSpec) -> SupplyCoverageParallelEnv:
    import pettingzoo

    import supply_env

    if spec.scenario in PAPER_IDS:
        env = pettingzoo.make("parallel", PAPER_IDS[spec.scenario], max_cycles=spec.steps, tau=spec.tau)
        return cast("SupplyCoverageParallelEnv", env)  # the registered entry point builds this class
    return supply_env.parallel_env(scenario=str(spec.scenario), delivery=True, max_cycles=spec.steps, tau=spec.tau)


def _make_policy(name: str, env, seed: int, tau: float | None):
    from supply_env.policies import scripted as policies

    if name == "qp":
        return policies.QPPolicy(env, tau=tau)
    if name == "qp-hidden":
        return policies.QPPolicy(env, hidden_capacity=True, tau=tau)
    if name == "lloyd":
        return policies.LloydPolicy(env, tau=tau)
    if name == "random":
        return policies.RandomPolicy(env, seed=seed)
    raise ValueError(f"policy must be one of {POLICIES}, got {name!r}")


def run_episode(spec: EpisodeSpec) -> dict:
    """Roll one episode out; the row has the demand left at every step (``remaining``)."""
    env = _make_env(spec)
    _, infos = env.reset(seed=spec.seed)
    start = env.scenario
    policy = _make_policy(spec.policy, env, spec.seed, env.tau)
    remaining = np.zeros(spec.steps + 1)  # after a termination nothing is left
    remaining[0] = next(iter(infos.values()))["demand_remaining"]
    step = 0
    while env.agents:
        _, _, _, _, infos = env.step(cast(dict, policy(None)))  # a ParallelEnv policy returns a dict
        step += 1
        remaining[step] = next(iter(infos.values()))["demand_remaining"]
    met = remaining[step] == 0.0
    env.close()
    # enough of every resource on board to meet every demand (else no policy can)
    meetable = bool(np.all(start.supplies.sum(axis=0) >= start.demands.sum(axis=0)))
    return {
        "scenario": spec.scenario,
        "policy": spec.policy,
        "seed": spec.seed,
        "num_robots": start.num_robots,
        "num_demands": start.num_demands,
        "initial_demand": float(remaining[0]),
        "meetable": meetable,
        "all_met": bool(met),
        "time_to_meet_s": float(step * start.dt) if met else float("inf"),
        "demand_left": float(remaining[step]),
        "fraction_left": float(remaining[step] / remaining[0]) if remaining[0] > 0 else 0.0,
        "final_cost": float(next(iter(infos.values()))["team_cost"]),
        "dt": start.dt,
        "remaining": remaining,
    }


def _worker_init() -> None:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def run_delivery(
    scenarios: tuple, trials: int, steps: int, tau: float | None, seed: int, workers: int, progress: bool
) -> list[dict]:
    """Every (scenario, policy, episode) of the table, in that order, run in ``workers`` processes."""
    from tqdm.auto import tqdm

    specs = [
        EpisodeSpec(scenario=sc, policy=name, seed=seed + t, steps=steps, tau=tau)
        for sc in scenarios
        for name in POLICIES
        for t in range(trials)
    ]
    rows: list[dict | None] = [None] * len(specs)
    with tqdm(total=len(specs), desc="delivery episodes", disable=not progress, unit="ep") as bar:
        if workers == 1:
            for k, spec in enumerate(specs):
                rows[k] = run_episode(spec)
                bar.update()
        else:
            import multiprocessing

            context = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_init) as pool:
                futures = {pool.submit(run_episode, spec): k for k, spec in enumerate(specs)}
                for future in as_completed(futures):
                    rows[futures[future]] = future.result()
                    bar.update()
    return rows  # type: ignore[return-value]


def summarise(rows: list[dict]) -> list[dict]:
    """Per (scenario, policy): episodes met, time to meet and demand left at the horizon."""
    out = []
    for sc in dict.fromkeys(r["scenario"] for r in rows):
        for name in POLICIES:
            group = [r for r in rows if r["scenario"] == sc and r["policy"] == name]
            if not group:
                continue
            times = np.array([r["time_to_meet_s"] for r in group])  # inf: not met by the horizon
            left = np.array([100.0 * r["fraction_left"] for r in group])
            # empirical quantiles (smallest time with at least that share of episodes met by it)
            t_q1, t_med, t_q3 = np.percentile(times, [25, 50, 75], method="inverted_cdf")
            l_q1, l_med, l_q3 = np.percentile(left, [25, 50, 75])
            met_times = times[np.isfinite(times)]
            feasible = left[[r["meetable"] for r in group]]  # episodes whose supply suffices
            out.append(
                {
                    "scenario": sc,
                    "policy": name,
                    "episodes": len(group),
                    "meetable": int(sum(r["meetable"] for r in group)),
                    "all_met": int(sum(r["all_met"] for r in group)),
                    "time_median_s": float(t_med),
                    "time_q1_s": float(t_q1),
                    "time_q3_s": float(t_q3),
                    "left_median_pct": float(l_med),
                    "left_q1_pct": float(l_q1),
                    "left_q3_pct": float(l_q3),
                    "left_mean_pct": float(left.mean()),
                    "time_median_met_s": float(np.median(met_times)) if met_times.size else float("nan"),
                    "left_median_meetable_pct": float(np.median(feasible)) if feasible.size else float("nan"),
                }
            )
    return out


def _time(x: float) -> str:
    return "not met" if not np.isfinite(x) else f"{x:.1f}"


def _maybe(x: float, unit: str = "") -> str:
    return "--" if np.isnan(x) else f"{x:.1f}{unit}"


def markdown(summary: list[dict], trials: int, steps: int, tau: float | None, dt: float = 0.1) -> str:
    """The table of `summarise` in Markdown."""
    horizon = steps * dt
    lines = [
        f"Delivery -- {trials} seeded episodes per scenario and policy, horizon {steps} steps of {dt:g} s "
        f"({horizon:g} s), tau = {tau}; time to meet all demand (empirical median [q1, q3]; 'not met' = beyond the "
        "horizon) and demand left at the horizon (% of the initial demand). 'Supply suffices': the team "
        "carries at least the total demand of every resource type, so that meeting all of it is possible:",
        "",
        "| scenario | policy | supply suffices | all demand met | time to meet (s) | time to meet where met, median (s) "
        "| demand left, median [q1, q3] | demand left, mean | demand left where supply suffices, median |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for s in summary:
        lines.append(
            f"| {s['scenario']} | {s['policy']} | {s['meetable']} of {s['episodes']} | {s['all_met']} of {s['episodes']} | "
            f"{_time(s['time_median_s'])} [{_time(s['time_q1_s'])}, {_time(s['time_q3_s'])}] | "
            f"{_maybe(s['time_median_met_s'])} | "
            f"{s['left_median_pct']:.1f} % [{s['left_q1_pct']:.1f}, {s['left_q3_pct']:.1f}] | {s['left_mean_pct']:.1f} % | "
            f"{_maybe(s['left_median_meetable_pct'], ' %')} |"
        )
    return "\n".join(lines) + "\n"


def remaining_figure(rows: list[dict], path: Path, *, title: str) -> Path:
    """Median fraction of the initial demand left over time (quartile band), per policy and scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = list(dict.fromkeys(r["scenario"] for r in rows))
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 3.8), constrained_layout=True, squeeze=False)
    for ax, sc in zip(axes[0], panels):
        for name in POLICIES:
            group = [r for r in rows if r["scenario"] == sc and r["policy"] == name]
            if not group:
                continue
            fraction = np.array([r["remaining"] / r["initial_demand"] for r in group])
            times = group[0]["dt"] * np.arange(fraction.shape[1])
            q1, med, q3 = np.percentile(fraction, [25, 50, 75], axis=0)
            (line,) = ax.plot(times, med, label=name)
            ax.fill_between(times, q1, q3, color=line.get_color(), alpha=0.15, linewidth=0)
        label = f"Scenario {sc}" if isinstance(sc, int) else Path(str(sc)).name
        episodes = len({r["seed"] for r in rows if r["scenario"] == sc})
        ax.set_title(f"{label} ({episodes} episodes per policy)")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("demand left / initial demand")
        ax.set_ylim(0.0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def run_part(cfg, report: dict) -> None:
    """The ``delivery`` part of ``supply-env reproduce`` (``cfg``: its resolved `Config`).

    Writes the outputs listed in the module docstring to ``cfg.out`` and puts the summary and
    its Markdown table in ``report["delivery"]``.
    """
    import csv
    import time

    scenarios = (str(cfg.scenario),) if getattr(cfg, "scenario", None) else tuple(PAPER_IDS)
    start = time.perf_counter()
    rows = run_delivery(scenarios, cfg.trials, cfg.steps, cfg.tau, cfg.seed, cfg.workers, cfg.progress)
    wall = time.perf_counter() - start
    fields = [k for k in rows[0] if k != "remaining"]
    with (cfg.out / "delivery_episodes.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    np.savez_compressed(
        cfg.out / "delivery_remaining.npz",
        remaining=np.array([r["remaining"] for r in rows]),
        scenario=np.array([str(r["scenario"]) for r in rows]),
        policy=np.array([r["policy"] for r in rows]),
        seed=np.array([r["seed"] for r in rows]),
    )
    summary = summarise(rows)
    dt = rows[0]["dt"]
    table = markdown(summary, cfg.trials, cfg.steps, cfg.tau, dt)
    remaining_figure(
        rows,
        cfg.out / "delivery_remaining.png",
        title=f"Demand left over time: median and quartiles over {cfg.trials} episodes, tau = {cfg.tau}",
    )
    report["delivery"] = {"wall_time_s": wall, "episodes": len(rows), "summary": summary, "markdown": table}
    print(f"\ndelivery: {len(rows)} episodes in {wall:.1f} s wall time with {cfg.workers} worker(s)")
