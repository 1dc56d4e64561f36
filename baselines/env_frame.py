"""One rendered frame of the environment after a `QPPolicy` rollout (the documentation's picture).

``python -m supply_env.baselines.env_frame docs/figures/env_frame.png [--scenario paper1 --seed 0 --steps 300]``
"""

from __future__ import annotations

import argparse

import matplotlib.image
import numpy as np

from supply_env.envs.parallel import parallel_env
from supply_env.policies.scripted import QPPolicy

__all__ = ["save_env_frame"]


def save_env_frame(path: str, *, scenario: str = "paper1", seed: int = 0, steps: int = 300) -> np.ndarray:
    """Roll `QPPolicy` for ``steps`` steps in the PettingZoo env and save its rgb_array frame.

    This produces the documentation's frame:
    ``python -m supply_env.baselines.env_frame docs/figures/env_frame.png``.
    """
    env = parallel_env(scenario=scenario, render_mode="rgb_array")
    env.reset(seed=seed)
    policy = QPPolicy(env, tau=env.tau)
    for _ in range(steps):
        actions = policy(None)
        assert isinstance(actions, dict)  # the PettingZoo env takes one action per agent
        env.step(actions)
    frame = env.render()
    assert frame is not None  # render_mode="rgb_array"
    matplotlib.image.imsave(path, frame)
    env.close()
    return frame


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="Save one rendered frame of the environment (QPPolicy rollout).")
    parser.add_argument("path", help="output PNG")
    parser.add_argument("--scenario", default="paper1")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    save_env_frame(args.path, scenario=args.scenario, seed=args.seed, steps=args.steps)
