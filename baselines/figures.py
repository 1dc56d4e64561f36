"""Figures of the reproduction (matplotlib, Agg backend, PNG files).

The configuration panels (density, Voronoi boundaries, robots and demands with their
quantities) are drawn by `supply_env.viz.plotting`; this module lays out the paper's figures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from supply_env.problem.scenario import Scenario
from supply_env.utils.files import atomic_path

__all__ = ["fig2_boxplot", "cost_curves", "configuration_figure", "hardware_figure"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fig2_boxplot(rows: list[dict], path: Path, *, title_note: str = "", intervals: dict | None = None) -> Path:
    """Fig. 2: box plots of the final cost J, known vs hidden capacity, per scenario (log y).

    Rows of other controllers (``row["controller"] == "lloyd"``, known capacities) get a third box.
    ``intervals[scenario]`` (the ``"ci"`` of `experiments.paired_summary`) draws each QP median's
    bootstrap 95 % interval as a red bar beside its box.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 4), constrained_layout=True)
    groups = [("qp", "known", "Known"), ("qp", "hidden", "Hidden"), ("lloyd", "known", "Lloyd (known)")]
    for ax, scenario in zip(axes, (1, 2)):
        data, labels = [], []
        for controller, capacity, label in groups:
            values = [
                r["final_cost"]
                for r in rows
                if r["scenario"] == scenario and r["capacity"] == capacity and r.get("controller", "qp") == controller
            ]
            if values:
                data.append(values)
                labels.append(label)
        ax.boxplot(data, tick_labels=labels, whis=1.5, widths=0.5)
        ci = (intervals or {}).get(scenario)
        if ci:
            for k, key in ((1, "known_median"), (2, "hidden_median")):
                low, high = ci[key]
                ax.plot([k + 0.32, k + 0.32], [low, high], color="tab:red", lw=3, solid_capstyle="butt")
            ax.plot([], [], color="tab:red", lw=3, label="median, bootstrap 95 % CI")
            ax.legend(fontsize=7, loc="upper right")
        for k, values in enumerate(data):  # every trial as a faint dot
            jitter = np.linspace(-0.12, 0.12, len(values)) if len(values) > 1 else [0.0]
            ax.plot(k + 1 + np.asarray(jitter), values, ".", color="0.4", alpha=0.5, ms=4)
        ax.set_yscale("log")
        ax.set_title(f"Scenario {scenario} ({len(data[0])} trials)")
        ax.set_ylabel("final cost J (eq. 9)")
        ax.grid(True, axis="y", which="both", alpha=0.3)
    if title_note:
        fig.suptitle(title_note, fontsize=9)
    with atomic_path(path) as tmp:  # a kill never leaves half a PNG
        fig.savefig(tmp, dpi=130)
    plt.close(fig)
    return path


def cost_curves(
    curves: dict[str, tuple[np.ndarray, np.ndarray]],
    path: Path,
    *,
    title: str,
    band: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> Path:
    """Cost against time on a log scale; ``curves[label] = (times, J)``, optional quartile bands."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.6), constrained_layout=True)
    for label, (times, cost) in curves.items():
        finite = np.isfinite(cost)
        (line,) = ax.plot(times[finite], cost[finite], label=label)
        if band and label in band:
            lo, hi = band[label]
            ax.fill_between(times[finite], lo[finite], hi[finite], color=line.get_color(), alpha=0.2)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("total cost J")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    with atomic_path(path) as tmp:  # a kill never leaves half a PNG
        fig.savefig(tmp, dpi=130)
    plt.close(fig)
    return path


def configuration_figure(
    panels: list[tuple[str, Scenario, np.ndarray]], curves: dict, path: Path, *, title: str, tau: float | None = None
) -> Path:
    """Final configurations (one panel each: ``(label, scenario, positions)``) and a cost plot.

    The configuration panels use `supply_env.viz.plotting.draw_configuration` (density on a log
    colour scale, Voronoi boundaries per partition, robots and demands with their quantities).
    """
    from supply_env.viz import plotting

    plt = _pyplot()
    n = len(panels)
    # panel widths follow the regions' aspect ratios (the hardware arena is 3:1)
    aspects = []
    for _, scenario, _ in panels:
        xmin, ymin, xmax, ymax = scenario.bounds
        aspects.append(max(1.0, (xmax - xmin) / (ymax - ymin)))
    height = 4.6 if max(aspects) < 1.5 else 3.8
    fig = plt.figure(figsize=((height - 0.6) * sum(aspects) + 1.3 * n + 5.0, height), constrained_layout=True)
    grid = fig.add_gridspec(1, n + 1, width_ratios=[a + 0.25 for a in aspects] + [1.0])
    for k, (label, scenario, positions) in enumerate(panels):
        ax = fig.add_subplot(grid[0, k])
        plotting.draw_configuration(ax, scenario, positions, colorbar=True, tau=tau)
        ax.set_title(label, fontsize=10)
    ax = fig.add_subplot(grid[0, n])
    _plot_costs(ax, curves)
    ax.set_title("cost over time", fontsize=10)
    fig.suptitle(title, fontsize=11)
    with atomic_path(path) as tmp:  # a kill never leaves half a PNG
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path


def _plot_costs(ax, curves: dict) -> None:
    """Cost curves on a log axis, or relative to J(0) when J barely changes (hardware)."""
    finite = {label: (t[np.isfinite(c)], c[np.isfinite(c)]) for label, (t, c) in curves.items()}
    spread = max(np.ptp(c) / abs(c[0]) for _, c in finite.values() if len(c))
    relative = spread < 1e-2
    for label, (times, cost) in finite.items():
        ax.plot(times, cost / cost[0] - 1.0 if relative else cost, label=label)
    if relative:
        ax.set_ylabel(f"J / J(0) - 1   (J(0) = {next(iter(finite.values()))[1][0]:.3g})")
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    else:
        ax.set_yscale("log")
        ax.set_ylabel("total cost J")
    ax.set_xlabel("time (s)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()


def hardware_figure(
    panels: list[tuple[str, Scenario, np.ndarray]], curves: dict, path: Path, *, title: str, tau: float | None = None
) -> Path:
    """Fig. 4 style: one final configuration per row (the 3:1 arena), cost curves on the right.

    The curves are ``J(t) / J(0)`` on a log axis, so controllers and sigma readings whose costs
    differ by 50 orders of magnitude share one plot (J(0) is in each label).
    """
    from supply_env.viz import plotting

    plt = _pyplot()
    n = len(panels)
    fig = plt.figure(figsize=(16.0, 2.7 * n + 0.6), constrained_layout=True)
    grid = fig.add_gridspec(n, 2, width_ratios=[1.5, 1.0])
    for k, (label, scenario, positions) in enumerate(panels):
        ax = fig.add_subplot(grid[k, 0])
        plotting.draw_configuration(ax, scenario, positions, colorbar=True, tau=tau)
        ax.set_title(label, fontsize=9)
    ax = fig.add_subplot(grid[:, 1])
    for label, (times, cost) in curves.items():
        finite = np.isfinite(cost)
        t, c = times[finite], cost[finite]
        ax.plot(t, c / c[0], label=f"{label} (J(0) = {c[0]:.3g})")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("J(t) / J(0)")
    ax.set_title("cost over time (Fig. 4(b) style)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=11)
    with atomic_path(path) as tmp:  # a kill never leaves half a PNG
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
