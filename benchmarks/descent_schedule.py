"""Lloyd, then the local descent of J: the residual policy's mean action with a hand-set schedule.

`training.residual_policy.ResidualActorCriticPolicy` acts with the mean

    (1 + alpha) lloyd + beta coupling + r

on the observation's step features (`supply_env.envs.layouts.step_block`: Lloyd's step and the
rest of the local descent direction of J, both over ``v_max``, and the episode's clock). Here
``r = 0`` and the gains follow a fixed schedule of the clock instead of a network: 0 (Lloyd's
controller) until ``--ramp``, then linearly to ``(--alpha, --beta)`` at ``--switch`` and held.
``alpha = -0.8, beta = 0.2`` is the local descent of J at gain 2/s on the paper's ``dt = 0.1``
(docs/maths.md §5.4): `benchmarks/beyond_lloyd.py`'s ``lloyd+local``, computed from what each
robot observes. Nothing is trained; the action is clipped to the action box as SB3 clips a
model's. It is what the residual policy's structure gives before PPO changes anything, so a
trained model's gain over it is what PPO learnt.

    python benchmarks/descent_schedule.py --scenario paper1 --episodes 50 --out-dir runs/descent_paper1
    python benchmarks/descent_schedule.py --write-start-model runs/descent_start.zip   # for --init-from

Prints the table of `supply-env evaluate` (the schedule and Lloyd on the same seeded episodes,
seeds 10000 + e, 500 steps, ``tau = 16``), the ratio of the median final J to Lloyd's and the
paired wins.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from supply_env.training.config import ConfigError, EvalConfig
from supply_env.training.evaluate import BatchedPolicy, evaluate

import supply_env
from supply_env.envs.layouts import STEP_COUPLING, STEP_ELAPSED, STEP_LLOYD

ENV_KWARGS = {"tau": 16.0, "demand_slots": 4, "step_features": True}


def schedule_policy(steps_start: int, ramp: float, switch: float, alpha: float, beta: float) -> BatchedPolicy:
    """The mean action ``(1 + a(t)) lloyd + b(t) coupling``, clipped to [-1, 1], with the gains
    ``(a, b)`` 0 before clock ``ramp``, ``(alpha, beta)`` after ``switch``, linear between."""
    lloyd = slice(steps_start + STEP_LLOYD.start, steps_start + STEP_LLOYD.stop)
    coupling = slice(steps_start + STEP_COUPLING.start, steps_start + STEP_COUPLING.stop)
    clock = steps_start + STEP_ELAPSED

    def act(obs: np.ndarray) -> np.ndarray:
        x = obs.astype(np.float64)
        weight = np.interp(x[:, clock], [ramp, switch], [0.0, 1.0])[:, None]
        mean = (1.0 + weight * alpha) * x[:, lloyd] + weight * beta * x[:, coupling]
        return np.clip(mean, -1.0, 1.0).astype(np.float32)

    return BatchedPolicy(act)


def write_start_model(out: Path, ramp: float, switch: float, alpha: float, beta: float) -> None:
    """``out`` (.zip, .json, .vecnormalize.*): the committed ``any-team`` with its read-outs
    (``action_net``, ``gain_net``, ``schedule``) zeroed and its schedule's columns at clock
    ``switch`` and later set to ``(alpha, beta)``: this script's policy as a model, the start of
    a PPO run from it (``supply-env train --init-from out.zip``). The schedule's hat basis ramps
    from the column before ``switch``: ``switch`` must be a column's clock and ``ramp`` the one
    before it (ValueError otherwise, before anything is written)."""
    import json
    import shutil

    import torch
    from stable_baselines3 import PPO
    from supply_env.training.evaluate import default_model_path
    from supply_env.training.model_files import policy_spec, sha256_file

    source = default_model_path("any-team")
    model = PPO.load(str(source), device="cpu")  # the committed file, trusted
    policy = model.policy
    bins = policy.gain_bins
    first = round(switch * (bins - 1))  # the first column the gains are held at
    if abs(switch * (bins - 1) - first) > 1e-9 or abs((switch - ramp) * (bins - 1) - 1) > 1e-9:
        raise ValueError(
            f"the schedule's columns are 1/{bins - 1} apart: --switch must be on one and --ramp on the one "
            f"before it, got {ramp} and {switch}"
        )
    policy.zero_read_outs()
    with torch.no_grad():
        policy.schedule.weight[:, first:] = (torch.tensor([alpha, beta]) / policy.gain_scale)[:, None]
    out = out.with_suffix("")
    model.save(str(out) + ".zip")
    suffixes = (".zip", ".vecnormalize.npz", ".vecnormalize.pkl")
    for suffix in suffixes[1:]:  # the reward statistics, unchanged
        shutil.copy(source.with_suffix(suffix), str(out) + suffix)
    meta = json.loads(source.with_suffix(".json").read_text())
    meta["warm_start"] = f"any-team with its read-outs zeroed and the schedule at ({alpha}, {beta}) from clock {switch}"
    meta["policy"] = policy_spec(model)
    meta["files_sha256"] = {suffix: sha256_file(str(out) + suffix) for suffix in suffixes}
    Path(str(out) + ".json").write_text(json.dumps(meta, indent=2) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--scenario", default="paper1")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument("--max-cycles", type=int, default=500)
    parser.add_argument("--ramp", type=float, default=0.5, help="clock where the gains start to move from 0")
    parser.add_argument("--switch", type=float, default=0.6, help="clock where they reach (alpha, beta)")
    parser.add_argument("--alpha", type=float, default=-0.8)
    parser.add_argument("--beta", type=float, default=0.2)
    parser.add_argument("--out-dir", default="runs/descent_schedule")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace the results in --out-dir (or the --write-start-model files)"
    )
    parser.add_argument(
        "--write-start-model",
        metavar="PATH",
        help="only write this policy as a model file (PATH.zip, for train --init-from) and exit",
    )
    args = parser.parse_args(argv)
    if not 0.0 <= args.ramp < args.switch <= 1.0:
        parser.error(f"--ramp and --switch must satisfy 0 <= ramp < switch <= 1, got {args.ramp} and {args.switch}")
    if args.write_start_model:
        target = Path(args.write_start_model).with_suffix(".zip")
        if target.exists() and not args.overwrite:
            parser.error(f"--write-start-model: {str(target)!r} exists; add --overwrite to replace it")
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            write_start_model(target, args.ramp, args.switch, args.alpha, args.beta)
        except ValueError as error:
            parser.error(f"--write-start-model: {error}")
        print(f"wrote {target}")
        return 0
    try:
        probe = supply_env.parallel_env(scenario=args.scenario, **ENV_KWARGS)
    except (ValueError, TypeError) as error:  # an unknown scenario name or file: one line, no traceback
        parser.error(f"--scenario: {error}")
    policy = schedule_policy(probe.observation_layout.steps_start, args.ramp, args.switch, args.alpha, args.beta)
    probe.close()
    cfg = EvalConfig(
        policies=["lloyd"],
        scenario=args.scenario,
        episodes=args.episodes,
        seed=args.seed,
        max_cycles=args.max_cycles,
        env_kwargs=dict(ENV_KWARGS),
        out_dir=args.out_dir,
        overwrite=args.overwrite,
        progress_bar=False,
    )
    try:
        summary, table = evaluate(cfg, policies={"lloyd-then-descent": policy})
    except ConfigError as error:  # e.g. --out-dir holds results already
        parser.error(str(error))
    print(table)
    rows = {row["policy"]: row for row in summary}
    ratio = rows["lloyd-then-descent"]["final_J_median"] / rows["lloyd"]["final_J_median"]
    wins = rows["lloyd-then-descent"]["win_rate_vs_lloyd"]
    print(f"median final J over Lloyd's: {ratio:.3f}; paired wins against Lloyd {wins:.0%} (ties count 1/2)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
