"""Learning curves of a training run (PNG), optionally with scripted-policy reference lines.

    python -m supply_env.training.curves runs/<run> --reference runs/<eval>/summary.csv \
        --out docs/figures/training_paper1.png
    python -m supply_env.training.curves runs/<seed0> runs/<seed1> runs/<seed2> --reference ... --out seeds.png

Panels: the periodic held-out evaluation (``eval.csv``: median final team cost J and median
episode-averaged J over the same seeded episodes every time, log scale, with the reference
policies' medians on those episodes as dashed lines), the training episode return (SB3's
``rollout/ep_rew_mean``, per robot, in the training reward's units) and the value function's
explained variance on active (non-padding) transitions.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path
from typing import Any

import numpy as np


def _read_csv(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _series(rows: list[dict[str, str]], x_key: str, y_key: str) -> tuple[np.ndarray, np.ndarray]:
    pts = [(float(r[x_key]), float(r[y_key])) for r in rows if r.get(y_key) not in (None, "") and r.get(x_key)]
    return (np.array([p[0] for p in pts]), np.array([p[1] for p in pts])) if pts else (np.array([]), np.array([]))


def read_references(summary_csv: str | Path | None) -> dict[str, tuple[float, float]]:
    """policy -> (median final J, median mean J) from an evaluation's summary.csv."""
    if summary_csv is None:
        return {}
    return {r["policy"]: (float(r["final_J_median"]), float(r["mean_J_median"])) for r in _read_csv(Path(summary_csv))}


def plot_learning_curves(
    run_dir: str | Path, out_png: str | Path, title: str = "", references: dict[str, tuple[float, float]] | None = None
) -> Path:
    """Write the learning-curve figure of ``run_dir`` to ``out_png`` and return its path.
    ``references`` None: the run's own ``eval_reference.csv`` (`runs.reference_levels`), if any."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    progress = _read_csv(run_dir / "progress.csv")
    evals = _read_csv(run_dir / "eval.csv")
    if references is None:
        references = read_references(run_dir / "eval_reference.csv")
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), constrained_layout=True)
    colours = _eval_panels(axes[0], {"PPO (deterministic)": evals}, references, "held-out eval")
    x, y = _series(progress, "time/total_timesteps", "rollout/ep_rew_mean")
    axes[1, 0].plot(x, y, lw=1.2, color=colours[0])
    axes[1, 0].set_title("training episode return per robot (training reward)", fontsize=10)
    x, y = _series(progress, "time/total_timesteps", "train/explained_variance_active")
    axes[1, 1].plot(x, y, lw=1.2, color=colours[0])
    axes[1, 1].set_title("value function explained variance (active slots)", fontsize=10)
    for ax in axes.flat:
        ax.set_xlabel("timesteps (robot slots)")
        ax.grid(alpha=0.3)
    return _save(fig, out_png, title)


def _save(fig: Any, out_png: str | Path, title: str) -> Path:
    """Title, write and close a figure; the folder is created."""
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title, fontsize=11)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def plot_seed_curves(
    run_dirs: list[str | Path],
    out_png: str | Path,
    title: str = "",
    references: dict[str, tuple[float, float]] | None = None,
) -> Path:
    """Several runs (training seeds) on one figure: each run's periodic-evaluation median final
    and episode-mean J (``eval.csv``), with the reference policies as dashed lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    runs = {Path(run_dir).name: _read_csv(Path(run_dir) / "eval.csv") for run_dir in run_dirs}
    _eval_panels(axes, runs, references or {}, "validation")
    for ax in axes:
        ax.set_xlabel("timesteps (robot slots)")
        ax.grid(alpha=0.3)
    return _save(fig, out_png, title)


def _eval_panels(axes: Any, runs: dict[str, list[dict[str, str]]], references: dict, title: str) -> list[str]:
    """The median final J and episode-mean J of each run's eval.csv rows on two panels (log
    scale where positive), the references dashed; returns the colour cycle."""
    import matplotlib.pyplot as plt

    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, key, index, label in (
        (axes[0], "final_J_median", 0, "final team cost J"),
        (axes[1], "mean_J_median", 1, "episode-mean J"),
    ):
        ys = [_series(rows, "timesteps", key) for rows in runs.values()]
        for r, (name, (x, y)) in enumerate(zip(runs, ys)):
            if x.size:
                ax.plot(x, y, "o-", ms=3, lw=1.3, color=colours[r % len(colours)], label=name)
        for c, (name, values) in enumerate(references.items(), start=len(runs)):
            ax.axhline(values[index], ls="--", lw=1.0, color=colours[c % len(colours)], label=name)
        if references or any(y.size for _, y in ys) and all(np.all(y > 0) for _, y in ys):
            ax.set_yscale("log")
        ax.set_title(f"{title}: {label} (median)", fontsize=10)
        _legend(ax)
    return colours


def _legend(ax: Any) -> None:
    """A legend of the labelled lines, or none where nothing was drawn (a run without
    evaluations): matplotlib warns on an empty legend."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)


def main(argv: list[str] | None = None) -> int:
    """Command line: plot a run folder's curves."""
    parser = argparse.ArgumentParser(
        prog="python -m supply_env.training.curves", description=(__doc__ or "").split("\n\n")[0]
    )
    parser.add_argument(
        "run_dirs", nargs="+", help="training run folder (progress.csv, eval.csv); several: one figure of their evals"
    )
    parser.add_argument(
        "--reference",
        default=None,
        help="summary.csv of an evaluation on the periodic-eval seeds (default: the run's eval_reference.csv)",
    )
    parser.add_argument("--out", default=None, help="PNG path (default: <run_dir>/learning_curves.png)")
    parser.add_argument("--title", default="", help="figure title")
    args = parser.parse_args(argv)
    references = read_references(args.reference) if args.reference else None
    if len(args.run_dirs) > 1:
        if args.out is None:
            parser.error("--out is required with several run folders")
        print(plot_seed_curves(args.run_dirs, args.out, args.title, references))
        return 0
    out = args.out or str(Path(args.run_dirs[0]) / "learning_curves.png")
    print(plot_learning_curves(args.run_dirs[0], out, args.title, references))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
