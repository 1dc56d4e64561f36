"""Warm start of the shared PPO actor by imitation (DAgger) of a scripted teacher.

The Lloyd baseline's action (a move to the mass-weighted centroid of the robot's own cells) is a
function of the robot's local observation, so the policy class can represent it exactly
(docs/training.md says why PPO from scratch needs the help). Round 0 rolls the teacher out and
records ``(observation, teacher action)`` for every robot; round r > 0 rolls the deterministic
learner out and labels each visited state with the teacher's action (DAgger: the data covers
the learner's own mistakes); after each round the actor's mean is refit (MSE) on all data so
far, the VecNormalize statistics updated with it. Episodes are reset with ``seed + 1000 + k``,
disjoint from the training and evaluation seeds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from supply_env.utils.files import atomic_write_text

TEACHERS = ("lloyd", "qp")
"""Scripted teachers available for the warm start."""


def collect(env: Any, teacher: Any, actor: Any, seeds: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Roll ``actor`` (or the teacher if ``actor`` is None) out on the seeded episodes; return
    every live robot's observation and the teacher's action at that state."""
    xs, ys = [], []
    for seed in seeds:
        observations, infos = env.reset(seed=seed)
        while env.agents:
            labels = teacher(observations)
            for agent in env.agents:
                if infos.get(agent, {}).get("present", True):  # absent robots (fixed roster) teach nothing
                    xs.append(np.asarray(observations[agent], dtype=np.float32))
                    ys.append(np.asarray(labels[agent], dtype=np.float32))
            actions = labels if actor is None else actor(observations)
            observations, _, _, _, infos = env.step(actions)
    return np.stack(xs), np.stack(ys)


def fit_actor(
    model: Any,
    vecnorm: Any,
    x: np.ndarray,
    y: np.ndarray,
    epochs: int,
    batch_size: int,
    learning_rate: float,
    rng: np.random.Generator,
) -> float:
    """Regress the actor's mean action on the teacher's actions (MSE); returns the last epoch's loss."""
    import torch

    policy = model.policy
    params = list(policy.mlp_extractor.policy_net.parameters()) + list(policy.action_net.parameters())
    if policy.share_features_extractor:
        params += list(policy.features_extractor.parameters())
    optimiser = torch.optim.Adam(params, lr=learning_rate)
    xn = vecnorm.normalize_obs(x) if vecnorm is not None else x
    xt = torch.as_tensor(xn, dtype=torch.float32)
    yt = torch.as_tensor(y, dtype=torch.float32)
    policy.set_training_mode(True)
    loss_value = float("nan")
    for _ in range(epochs):
        order = torch.as_tensor(rng.permutation(len(xt)))
        total = 0.0
        for start in range(0, len(xt), batch_size):
            idx = order[start : start + batch_size]
            features = policy.extract_features(xt[idx], policy.pi_features_extractor)
            latent_pi = policy.mlp_extractor.forward_actor(features)
            mean = policy.action_net(latent_pi)
            loss = torch.mean((mean - yt[idx]) ** 2)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += loss.item() * len(idx)
        loss_value = total / len(xt)
    policy.set_training_mode(False)
    return loss_value


def dagger_warm_start(cfg: Any, model: Any, run_dir: Path) -> list[dict[str, float]]:
    """Run ``cfg.bc_rounds`` DAgger rounds with ``cfg.bc_teacher``; log them to <run>/bc.csv."""
    from .config import reward_argument
    from .envs import make_parallel_env
    from .evaluate import ModelPolicy, resolve_policy

    if cfg.bc_teacher not in TEACHERS:
        raise ValueError(f"TrainConfig.bc_teacher must be one of {TEACHERS}, got {cfg.bc_teacher!r}")
    env = make_parallel_env(cfg.scenario, cfg.max_cycles, reward_argument(cfg.reward), cfg.env_kwargs)
    # the policy registry's controller, at the env's quadrature accuracy
    teacher = resolve_policy(cfg.bc_teacher).per_env(env, cfg.scenario, 0, getattr(env.unwrapped, "tau", None))
    vecnorm = model.get_vec_normalize_env()
    rng = np.random.default_rng(cfg.seed)
    xs, ys, log = [], [], []
    next_seed = cfg.seed + 1000
    for r in range(cfg.bc_rounds):
        seeds = list(range(next_seed, next_seed + cfg.bc_episodes))
        next_seed += cfg.bc_episodes
        actor = None if r == 0 else ModelPolicy.of_model(model, vecnorm)  # deterministic
        x, y = collect(env, teacher, actor, seeds)
        xs.append(x)
        ys.append(y)
        if vecnorm is not None and vecnorm.norm_obs:
            vecnorm.obs_rms.update(x)
        loss = fit_actor(
            model, vecnorm, np.concatenate(xs), np.concatenate(ys), cfg.bc_epochs, 256, cfg.bc_learning_rate, rng
        )
        log.append({"round": r, "samples": int(sum(len(a) for a in xs)), "mse": loss})
        print(f"DAgger round {r}: {log[-1]['samples']} samples, actor MSE {loss:.5f}", flush=True)
    env.close()
    lines = ["round,samples,mse"] + [f"{row['round']},{row['samples']},{row['mse']!r}" for row in log]
    atomic_write_text(run_dir / "bc.csv", "\n".join(lines) + "\n")
    return log
