"""Train a PPO policy briefly, then load it in Python and compare it with the QP controller.

Run:  python examples/train_and_evaluate.py [run_folder]
Needs the ``train`` extra (Stable-Baselines3, torch). The training is tiny (a few thousand
timesteps, about a minute): enough to show the commands and files, not to learn the task; the
project's recipes are in training/hyperparams/ (docs/training.md).
"""

import subprocess
import sys
import tempfile
from pathlib import Path

from supply_env.training.evaluate import ModelPolicy

import supply_env
from supply_env.policies.scripted import QPPolicy

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="supply_env_example_"))
command = [
    sys.executable, "-m", "supply_env.cli", "train",
    "--scenario", "paper1", "--max-cycles", "50", "--n-envs", "2",
    "--total-timesteps", "2000", "--n-steps", "64", "--batch-size", "128",
    "--eval-freq", "0", "--checkpoint-freq", "0", "--progress-bar", "false",
    "--out-dir", str(out), "--run-name", "tiny", "--bc-teacher", "none",
]  # fmt: skip
subprocess.run(command, check=True)
model_file = out / "tiny" / "model.zip"
print(f"trained model: {model_file}")

learned = ModelPolicy(model_file)  # the saved observation normaliser comes with it
for name, make in (("ppo (tiny)", lambda env: learned), ("qp", QPPolicy)):
    env = supply_env.parallel_env(scenario="paper1", max_cycles=50, **learned.meta.get("env_kwargs", {}))
    policy = make(env)
    observations, infos = env.reset(seed=10000)
    while env.agents:
        observations, _, _, _, infos = env.step(policy(observations))
    cost = next(info["team_cost"] for info in infos.values() if info["present"])
    print(f"{name:12s} final J after 50 steps: {cost:.4g} (lower is better)")
