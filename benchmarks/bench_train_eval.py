"""CPU time of `supply-env train`'s periodic evaluation: batched env against one ParallelEnv.

`training.sb3_backend.evaluation_rows` runs the periodic evaluation's episodes as copies of one
batched env where it applies; with `evaluate.batched_unsupported` forced it runs them
one ParallelEnv episode after the other. Both give the same rows (checked every round).

    OPENBLAS_NUM_THREADS=1 NUMBA_NUM_THREADS=1 python benchmarks/bench_train_eval.py --rounds 3
"""

from __future__ import annotations

import argparse
import time
from types import SimpleNamespace

from supply_env.training import evaluate
from supply_env.training.config import TrainConfig
from supply_env.training.evaluate import ModelPolicy, model_path
from supply_env.training.sb3_backend import evaluation_rows

from supply_env.maths.threads import use_torch_friendly_threading


def main() -> None:
    parser = argparse.ArgumentParser(description="CPU time of the periodic evaluation of supply-env train.")
    parser.add_argument("--model", default="scratch", help="committed model name or .zip")
    parser.add_argument("--scenario", default="paper1")
    parser.add_argument("--episodes", type=int, default=4, help="eval_episodes (ppo_scratch.yml: 4)")
    parser.add_argument("--steps", type=int, default=200, help="max_cycles (ppo_scratch.yml: 200)")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    use_torch_friendly_threading()
    loaded = ModelPolicy(model_path(args.model))
    model = SimpleNamespace(predict=loaded.model.predict, get_vec_normalize_env=lambda: loaded.vecnorm)
    cfg = TrainConfig(
        scenario=args.scenario,
        obs_features=loaded.meta.get("obs_features", "none"),
        max_cycles=args.steps,
        eval_episodes=args.episodes,
        eval_seed=20000,
        env_kwargs={"tau": 32.0},
    )
    original = evaluate.batched_unsupported
    evaluation_rows(model, cfg, {})  # compile and load once
    cache: dict = {}
    batched, looped = [], []
    for _ in range(args.rounds):
        start = time.process_time()
        rows_batched = evaluation_rows(model, cfg, {})
        batched.append(time.process_time() - start)
        evaluate.batched_unsupported = lambda *a: "forced"  # type: ignore[assignment]
        start = time.process_time()
        rows_looped = evaluation_rows(model, cfg, cache)
        looped.append(time.process_time() - start)
        evaluate.batched_unsupported = original
        assert rows_batched == rows_looped, "the two paths gave different rows"
    b, lo = sorted(batched)[len(batched) // 2], sorted(looped)[len(looped) // 2]
    print(
        f"{args.model} on {args.scenario}, {args.episodes} episodes x {args.steps} steps, tau 32, medians of {args.rounds}"
    )
    print(f"CPU s: batched {b:.2f}, one episode at a time {lo:.2f}, ratio {lo / b:.2f}x")


if __name__ == "__main__":
    main()
