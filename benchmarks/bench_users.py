"""The batched env's users before and after: ``supply-env train``, ``evaluate``, Fig. 2.

Each figure is measured in alternating rounds (before, after, before, ...) in this one
process, and the median of each is reported with the ratio, because absolute times drift on a
shared machine:

- ``train``: timesteps per second of ``supply-env train`` on paper 1 with its packaged
  hyperparameters (``--bc-teacher none``, no evaluations, checkpoints or TensorBoard;
  ``--total-timesteps`` a few rollouts), with its one adapter for supply_env scenarios (all
  copies in one vector env; the former per-copy adapter is gone, so this part has no
  "before" and reports the "after" rounds alone); SB3's own
  timesteps over the wall time of ``model.learn`` (rollouts and PPO updates), and over its
  CPU time (the process's, all threads: with ``NUMBA_NUM_THREADS=1`` and the one torch
  thread of the recipes, the work done, which the other jobs of a shared machine change
  less than the wall time). With
  ``--hyperparams training/hyperparams/ppo_scratch.yml`` it times the from-scratch recipe,
  whose shaping (difference reward, centroid feature) runs as `training.shaping.BatchedShaping`;
- ``evaluate``: wall time of ``supply-env evaluate`` (qp, qp-hidden, lloyd, stationary,
  random and the committed model) on paper 1, the episodes one at a time (the former path:
  ``evaluate.PolicyEntry.batchable`` is False) against ``--num-envs`` of them as copies;
- ``fig2``: wall time of ``supply-env reproduce --parts fig2`` with ``--batch 1`` (one
  simulation at a time, the former path) against ``--batch``.

The rows of evaluate and the Fig. 2 trials are the same either way (tests/test_batched_*);
only the wall time differs.

    python benchmarks/bench_users.py [--rounds 2] [--train-timesteps 15360] [--hyperparams YAML]
        [--episodes 8] [--max-cycles 100] [--trials 4] [--steps 100] [--batch 16]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np


def time_train(timesteps: int, n_envs: int, folder: Path, hyperparams: str | None = None) -> dict[str, float]:
    """Timesteps per second of one ``supply-env train`` run: SB3's count over learn()'s wall
    time (``timesteps/s``) and over its CPU time (``timesteps/CPU s``)."""
    from stable_baselines3 import PPO
    from supply_env.training import train

    name = f"train_{time.monotonic_ns()}"
    argv = ["--scenario", "paper1", "--bc-teacher", "none", "--n-envs", str(n_envs)]
    argv += [] if hyperparams is None else ["--hyperparams", hyperparams]
    argv += ["--total-timesteps", str(timesteps), "--eval-freq", "0", "--checkpoint-freq", "0"]
    argv += ["--tensorboard", "false", "--progress-bar", "false", "--out-dir", str(folder), "--run-name", name]
    learn, cpu = PPO.learn, []

    def timed_learn(self, *args, **kwargs):
        start = time.process_time()
        try:
            return learn(self, *args, **kwargs)
        finally:
            cpu.append(time.process_time() - start)

    with mock.patch.object(PPO, "learn", timed_learn):
        run = train.train(train.parse_args(argv))
    meta = json.loads((run / "model.json").read_text())
    steps = meta["num_timesteps"]
    return {"timesteps/s": steps / meta["wall_time_s"], "timesteps/CPU s": steps / cpu[0]}


def time_evaluate(batched: bool, episodes: int, max_cycles: int, num_envs: int, folder: Path) -> float:
    """Wall time (s) of one ``supply-env evaluate`` of every scripted policy and the committed model."""
    from supply_env.training import evaluate
    from supply_env.training.config import EvalConfig

    cfg = EvalConfig(
        policies=["qp", "qp-hidden", "lloyd", "stationary", "random", "default"],
        scenario="paper1",
        episodes=episodes,
        max_cycles=max_cycles,
        out_dir=str(folder / f"eval_{time.monotonic_ns()}"),
        progress_bar=False,
        num_envs=num_envs,
    )
    start = time.perf_counter()
    if batched:
        evaluate.evaluate(cfg, command="bench")
    else:
        with mock.patch.object(evaluate.PolicyEntry, "batchable", lambda self: False):
            evaluate.evaluate(cfg, command="bench")
    return time.perf_counter() - start


def time_fig2(batch: int, workers: int, trials: int, steps: int, folder: Path) -> float:
    """Wall time (s) of ``supply-env reproduce --parts fig2``."""
    from supply_env.baselines import reproduce

    out = folder / f"fig2_{time.monotonic_ns()}"
    argv = ["--parts", "fig2", "--trials", str(trials), "--steps", str(steps), "--workers", str(workers)]
    argv += ["--batch", str(batch), "--no-progress", "--bootstrap", "200", "--out", str(out)]
    start = time.perf_counter()
    reproduce.main(argv)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument(
        "--parts", nargs="+", default=["train", "evaluate", "fig2"], choices=["train", "evaluate", "fig2"]
    )
    parser.add_argument("--train-timesteps", type=int, default=15_360, help="2 rollouts of paper 1's 4 x 128 x 15")
    parser.add_argument("--n-envs", type=int, default=4, help="training env copies (paper 1's hyperparameters: 4)")
    parser.add_argument("--hyperparams", default=None, help="training YAML (default: the packaged ppo.yml)")
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--max-cycles", type=int, default=100)
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--batch", type=int, default=16, help="--num-envs of evaluate and --batch of reproduce")
    parser.add_argument("--workers", type=int, default=1, help="--workers of the Fig. 2 runs")
    args = parser.parse_args()

    from supply_env.maths.threads import use_torch_friendly_threading

    use_torch_friendly_threading()  # torch (training, the model) and the batched kernels share this process
    cases = {
        "train": (
            "timesteps/s",
            lambda before, folder: time_train(args.train_timesteps, args.n_envs, folder, args.hyperparams),
        ),
        "evaluate": (
            "wall s",
            lambda before, folder: time_evaluate(not before, args.episodes, args.max_cycles, args.batch, folder),
        ),
        "fig2": (
            "wall s",
            lambda before, folder: time_fig2(
                1 if before else args.batch, args.workers, args.trials, args.steps, folder
            ),
        ),
    }
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for part in args.parts:
            unit, run = cases[part]
            samples: dict[tuple[str, str], list[float]] = {}
            labels = ("after",) if part == "train" else ("before", "after")  # train: one adapter, no before
            for _ in range(args.rounds):
                for label in labels:
                    found = run(label == "before", folder)
                    for name, value in (found if isinstance(found, dict) else {unit: found}).items():
                        samples.setdefault((name, label), []).append(value)
                        print(f"{part} {label}: {value:.4g} {name}", flush=True)
            for name in dict.fromkeys(n for n, _ in samples):
                before, after = samples.get((name, "before"), []), samples[(name, "after")]
                ratios = ", ".join(f"{a / b:.2f}" for a, b in zip(after, before)) or "-"
                medians = {
                    "before": float(np.median(before)) if before else float("nan"),
                    "after": float(np.median(after)),
                }
                results[f"{part} ({name})"] = (name, medians, ratios)

    print(
        f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'default')}; medians of {args.rounds} "
        "alternating rounds\n"
    )
    print("| user | unit | before | after | after / before | the rounds' after / before |")
    print("| --- | --- | ---: | ---: | ---: | --- |")
    for part, (unit, r, ratios) in results.items():
        ratio = r["after"] / r["before"]
        print(f"| {part} | {unit} | {r['before']:.4g} | {r['after']:.4g} | {ratio:.2f} | {ratios} |")


if __name__ == "__main__":
    main()
