"""The held-out table of the any-team policy (docs/training.md, "A policy for any team").

Models (one per training seed) against Lloyd, QP and QP-hidden on the held-out scenarios, each
seed's checkpoint picked by `best_checkpoint`, the seeds summarised as mean +- sd::

    python -m supply_env.training.held_out --runs runs/set_s0 runs/set_s1 runs/set_s2 \\
        --out-dir runs/held_out

Every scenario is one `supply-env evaluate` (its folder under ``--out-dir``), on the same seeded
episodes for every policy; ``--reuse`` passes earlier baseline evaluations on. The table
(held_out.md, held_out.csv) and a figure (held_out.png: each seed's median final J over
Lloyd's, beside QP's and QP-hidden's) are written to ``--out-dir``.
"""

from __future__ import annotations

import csv
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from supply_env.utils.flags import ConfigError, Flag, JsonDict

from .config import EvalConfig, parse
from .evaluate import evaluate, paired_win_rate, policy_labels, read_episodes

__all__ = ["HeldOutConfig", "DEFAULT_SCENARIOS", "BASELINES", "best_checkpoint", "main"]

#: The held-out scenarios and their episode counts (the largest teams cost the most per episode).
DEFAULT_SCENARIOS = (
    "paper1:50",
    "paper2:50",
    "mixed-n64:20",
    "mixed-n128:10",
    "mixed-m6:20",
    "mixed-triangle:20",
    "mixed-irregular:20",
)

#: The scripted policies every model is compared with.
BASELINES = ("lloyd", "qp", "qp-hidden")


@dataclass
class HeldOutConfig:
    """Evaluate trained models on the held-out scenarios against Lloyd, QP and QP-hidden."""

    runs: list[str] = field(default_factory=list)
    """Training run folders (one per seed): each contributes the checkpoint `best_checkpoint` picks."""
    out_dir: str = "runs/held_out"
    """Folder of the evaluations (one per scenario) and of the table and figure."""
    scenarios: list[str] = field(default_factory=lambda: list(DEFAULT_SCENARIOS))
    """Held-out scenarios as name:episodes (episodes seed, seed + 1, ...)."""
    seed: int = 10_000
    """Seed of the first episode of every scenario (disjoint from training's and validation's)."""
    max_cycles: int = 500
    """Episode length."""
    env_kwargs: JsonDict = field(default_factory=lambda: {"tau": 16.0, "demand_slots": 4})
    """Env keywords of every policy (a model also keeps its training ones, except tau)."""
    selection: str = "best"
    """"best": the checkpoint of the lowest validation median final J; "final": the run's model.zip."""
    reuse: list[str] = field(default_factory=list)
    """Earlier evaluation folders whose scripted-policy episodes are reused (`supply-env evaluate --reuse`)."""
    progress_bar: Flag = False
    """Show each evaluation's progress bar."""


def best_checkpoint(run_dir: str | Path) -> tuple[int, Path]:
    """The selection rule: the checkpoint of the periodic evaluation (``eval.csv``: the
    validation episodes, seeds 20000 + e, never the held-out ones) with the lowest median final
    J, the later one on a tie; the evaluation before training (timesteps 0) is not a candidate.
    Returns (timesteps, model path): ``checkpoints/ppo_<timesteps>.zip``, or ``model.zip`` for
    the evaluation at the end of training."""
    run = Path(run_dir)
    try:
        with open(run / "eval.csv", newline="") as f:
            rows = [(int(r["timesteps"]), float(r["final_J_median"])) for r in csv.DictReader(f)]
    except (OSError, KeyError, ValueError) as e:
        raise ConfigError(f"HeldOutConfig.runs: {run} has no readable eval.csv ({e})") from None
    candidates = [(j, -t) for t, j in rows if t > 0 and math.isfinite(j)]
    if not candidates:
        raise ConfigError(f"HeldOutConfig.runs: {run}/eval.csv has no evaluation after training started")
    timesteps = -min(candidates)[1]
    path = run / "checkpoints" / f"ppo_{timesteps}.zip"
    if not path.exists() and timesteps == rows[-1][0] and (run / "model.zip").exists():
        path = run / "model.zip"  # the final evaluation, after the last periodic checkpoint
    if not path.exists():
        raise ConfigError(f"HeldOutConfig.runs: {run} has no model for its best evaluation, at {timesteps} timesteps")
    return timesteps, path


def _scenario_specs(specs: list[str]) -> list[tuple[str, int]]:
    out = []
    for spec in specs:
        name, _, count = spec.rpartition(":")
        if not name or not count.isdigit() or int(count) < 1:
            raise ConfigError(f"HeldOutConfig.scenarios: expected name:episodes (episodes >= 1), got {spec!r}")
        out.append((name, int(count)))
    return out


def _final_costs(folder: Path, labels: list[str]) -> dict[str, np.ndarray]:
    """Each policy's final J per episode, in seed order, from an evaluation's episodes.csv."""
    rows = sorted(read_episodes(folder / "episodes.csv"), key=lambda r: int(r["seed"]))
    return {label: np.array([float(r["J_final"]) for r in rows if r["policy"] == label]) for label in labels}


def _mean_sd(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.3g}"
    return f"{np.mean(values):.3g} ± {np.std(values, ddof=1):.2g}"


def ratio_interval(
    costs: dict[str, np.ndarray], models: list[str], level: float = 0.9, resamples: int = 2000
) -> tuple[float, float]:
    """A bootstrap interval of the seeds' mean median-final-J ratio to Lloyd's, over episodes.

    Each resample draws the episodes with replacement, the same draw for every policy (the
    costs are paired by episode), and takes the mean over ``models`` of median(model) /
    median(Lloyd). The interval says how far the table's ratio moves with the draw of held-out
    episodes alone: over 50 episodes the median of 50 final costs is set by the few episodes
    around it. A fixed generator (seed 0), so the table is reproducible.
    """
    lloyd = costs["lloyd"]
    rng = np.random.default_rng(0)
    draws = rng.integers(lloyd.size, size=(resamples, lloyd.size))
    ratios = np.mean([np.median(costs[m][draws], axis=1) for m in models], axis=0) / np.median(lloyd[draws], axis=1)
    low, high = np.quantile(ratios, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return float(low), float(high)


def summarise(costs: dict[str, np.ndarray], models: list[str]) -> dict[str, Any]:
    """The table row of one scenario: the models' median final J, its ratio to Lloyd's and their
    paired win rates (one value per model), the ratio's bootstrap interval over episodes
    (`ratio_interval`, of the seeds' mean), and the baselines' medians."""
    lloyd = float(np.median(costs["lloyd"]))
    row: dict[str, Any] = {f"{b}_median": float(np.median(costs[b])) for b in BASELINES}
    row |= {f"{b}_over_lloyd": row[f"{b}_median"] / lloyd for b in ("qp", "qp-hidden")}
    row["model_median"] = [float(np.median(costs[m])) for m in models]
    row["model_over_lloyd"] = [v / lloyd for v in row["model_median"]]
    row["model_over_lloyd_interval"] = ratio_interval(costs, models)
    for b in BASELINES:
        row[f"wins_vs_{b}"] = [paired_win_rate(costs[m], costs[b]) for m in models]
    return row


def write_table(out_dir: Path, rows: dict[str, dict[str, Any]], selected: list[tuple[str, int, Path]]) -> Path:
    """held_out.md and held_out.csv: one row per scenario, the seeds as mean +- sd."""
    lines = [
        "Median final J over the held-out episodes; the model columns are the mean ± sd over the "
        f"{len(selected)} training run{'s' if len(selected) != 1 else ''} of each run's median (selected checkpoints: "
        + ", ".join(f"{run} at {t}" for run, t, _ in selected)
        + "). The interval is a 90 % bootstrap interval of the seeds' mean model / Lloyd over the "
        "draw of episodes (`ratio_interval`).",
        "",
        "| scenario | model | model / Lloyd | 90 % interval, episodes | Lloyd | QP / Lloyd | QP-hidden / Lloyd "
        "| model wins vs Lloyd | vs QP | vs QP-hidden |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, r in rows.items():
        cells = [
            name,
            _mean_sd(r["model_median"]),
            _mean_sd(r["model_over_lloyd"]),
            "{:.3g}-{:.3g}".format(*r["model_over_lloyd_interval"]),
            f"{r['lloyd_median']:.3g}",
            f"{r['qp_over_lloyd']:.3g}",
            f"{r['qp-hidden_over_lloyd']:.3g}",
            *(_mean_sd(r[f"wins_vs_{b}"]) for b in BASELINES),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    (out_dir / "held_out.md").write_text("\n".join(lines) + "\n")
    with open(out_dir / "held_out.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["scenario", "run", "checkpoint_timesteps", "model_median", "lloyd_median", "qp_median",
                         "qp-hidden_median", "wins_vs_lloyd", "wins_vs_qp", "wins_vs_qp-hidden"])  # fmt: skip
        for name, r in rows.items():
            for k, (run, t, _) in enumerate(selected):
                writer.writerow([name, run, t, r["model_median"][k], r["lloyd_median"], r["qp_median"],
                                 r["qp-hidden_median"], *(r[f"wins_vs_{b}"][k] for b in BASELINES)])  # fmt: skip
    return out_dir / "held_out.md"


def plot(out_dir: Path, rows: dict[str, dict[str, Any]], runs: list[str]) -> Path:
    """held_out.png: per scenario, each seed's median final J over Lloyd's and their mean with its
    bootstrap interval over episodes (`ratio_interval`), beside QP's and QP-hidden's."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(rows)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(names) + 2.0) + 2.0, 4.2), constrained_layout=True)
    for k, run in enumerate(runs):
        ax.plot(x - 0.15 + 0.1 * k, [rows[n]["model_over_lloyd"][k] for n in names], "o", ms=6, label=f"model: {run}")
    mean = np.array([np.mean(rows[n]["model_over_lloyd"]) for n in names])
    low, high = np.array([rows[n]["model_over_lloyd_interval"] for n in names]).T
    ax.errorbar(x - 0.15 + 0.1 * len(runs), mean, yerr=[mean - low, high - mean], fmt="_", color="k", ms=10,
                capsize=3, label="mean of the seeds,\n90 % interval over episodes")  # fmt: skip
    ax.plot(x + 0.25, [rows[n]["qp_over_lloyd"] for n in names], "s", color="0.35", label="QP")
    ax.plot(x + 0.35, [rows[n]["qp-hidden_over_lloyd"] for n in names], "^", color="0.6", label="QP-hidden")
    ax.axhline(1.0, color="k", lw=1.0, label="Lloyd")
    ax.axhline(0.95, color="k", lw=0.8, ls=":", label="0.95 x Lloyd")
    ax.set_yscale("log")
    plain = matplotlib.ticker.FuncFormatter(lambda value, _: f"{value:g}")  # 2, 3, not 2 x 10^0
    ax.yaxis.set_major_formatter(plain)
    ax.yaxis.set_minor_formatter(plain)
    ax.set_xticks(x, names, rotation=20)
    ax.set_ylabel("median final J / Lloyd's")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # outside: never over a marker
    ax.set_title("held-out episodes: lower is better", fontsize=10)
    fig.savefig(out_dir / "held_out.png", dpi=110)
    plt.close(fig)
    return out_dir / "held_out.png"


def run(cfg: HeldOutConfig) -> Path:
    """Select each run's checkpoint, evaluate every scenario, write the table and the figure."""
    if not cfg.runs:
        raise ConfigError("HeldOutConfig.runs: give at least one training run folder")
    if cfg.selection not in ("best", "final"):
        raise ConfigError(f"HeldOutConfig.selection must be 'best' or 'final', got {cfg.selection!r}")
    scenarios = _scenario_specs(cfg.scenarios)
    selected = []
    for run_dir in cfg.runs:
        if cfg.selection == "final":
            t, path = -1, Path(run_dir) / "model.zip"
        else:
            t, path = best_checkpoint(run_dir)
        selected.append((Path(run_dir).name, t, path))
        print(f"{run_dir}: {path}" + (f" (validation best, {t} timesteps)" if t >= 0 else ""), flush=True)
    specs = [str(path) for _, _, path in selected]
    models = policy_labels(specs)
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = {}
    for name, episodes in scenarios:
        folder = out_dir / name
        eval_cfg = EvalConfig(
            policies=[*specs, *BASELINES],
            scenario=name,
            episodes=episodes,
            seed=cfg.seed,
            max_cycles=cfg.max_cycles,
            env_kwargs=dict(cfg.env_kwargs),
            out_dir=str(folder),
            progress_bar=cfg.progress_bar,
            overwrite=True,
            reuse=list(cfg.reuse),
        )
        evaluate(eval_cfg, command="python -m supply_env.training.held_out")
        rows[name] = summarise(_final_costs(folder, [*models, *BASELINES]), models)
        print(f"{name}: model / Lloyd " + ", ".join(f"{v:.3g}" for v in rows[name]["model_over_lloyd"]), flush=True)
    table = write_table(out_dir, rows, selected)
    plot(out_dir, rows, [run for run, _, _ in selected])
    return table


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    cfg = parse(
        HeldOutConfig, argv, prog="python -m supply_env.training.held_out", description=(__doc__ or "").split("\n\n")[0]
    )
    try:
        table = run(cfg)
    except ConfigError as e:
        print(f"held_out: error: {e}", file=sys.stderr)
        return 2
    print(table.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
