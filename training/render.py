"""Record one episode of a policy as a video: ``supply-env render``.

    supply-env render --policy qp --scenario paper1 --out runs/qp_paper1.gif
    supply-env render --policy default --scenario paper1 --every 10 --out runs/model.mp4
    supply-env render --policy runs/try1 --scenario paper1 --seed 10003 --out runs/try1.gif

Frames are the environment's ``render_mode="rgb_array"`` (the paper's figures: the total
density as a heat map, the Voronoi cells, each robot's centroid and the arrow to it, the
demands; the title gives the time and the team cost J). The episode is reset with ``--seed``
and the policy acts as in ``supply-env evaluate`` (the same policy names, the same env
keywords for a model, the same controller accuracy), so ``--seed 10000`` shows evaluate's
episode 0. A frame is drawn at reset, then every ``--every`` steps and after the last step.

The suffix of ``--out`` picks the format: ``.gif`` (Pillow, which comes with matplotlib) or
``.mp4`` (H.264 through imageio-ffmpeg: ``pip install 'supply_env[video]'``).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from supply_env.maths.threads import use_torch_friendly_threading
from supply_env.utils.flags import ConfigError, Flag, JsonDict
from supply_env.utils.flags import parse as parse_flags
from supply_env.viz.video import VideoWriter, missing_writer

from .config import SUPPLY_SCENARIOS, check_field, check_scenario, is_supply_scenario
from .envs import make_parallel_env
from .evaluate import NAMED_MODELS, SCRIPTED, check_layout, model_path, policy_labels, resolve_policy
from .rllib_policy import is_rllib_spec

__all__ = ["RenderConfig", "parse_args", "policy_spec", "render", "main"]

SB3_MODEL = "model.zip"
"""The final model's file name in a ``supply-env train`` run folder (SB3 backend)."""


@dataclass
class RenderConfig:
    """Record one episode of a policy on a scenario as a GIF or mp4."""

    policy: str = "qp"
    """The policy: qp, qp-hidden, lloyd, stationary, random, a committed model (default, scratch, imitation, scratch-paper2, any-team, any-team-hidden), a model .zip, or a run folder of supply-env train (its final model)."""
    scenario: str = "paper1"
    """Scenario of the episode: paper1, paper2, mixed, mixed-wide, mixed-papers, a held-out variant of mixed (mixed-n64, mixed-n128, mixed-m6, mixed-triangle, mixed-irregular), hardware1, hardware2 or a scenario file .yaml/.json (docs/scenario_files.md); a model must have been trained on a scenario with the same observation layout."""
    seed: int = 10_000
    """Reset seed of the episode (10000: evaluate's first episode)."""
    max_cycles: int = 500
    """Episode length in steps (the paper's horizon: 500 steps of dt = 0.1 s)."""
    every: int = 5
    """Steps between frames (a frame at reset, every `every` steps and after the last step)."""
    fps: float = 10.0
    """Frames per second of playback."""
    out: str = "runs/render.gif"
    """The video file: .gif (Pillow) or .mp4 (imageio-ffmpeg, the video extra); replaced if it exists."""
    env_kwargs: JsonDict = field(default_factory=dict)
    """Keyword arguments of supply_env.parallel_env; a model also keeps its training ones (its observation layout) except tau."""
    controller_tau: float | None = None
    """Quadrature accuracy of the scripted controllers (qp, qp-hidden, lloyd); None = the env's own tau."""
    deterministic: Flag = True
    """Learned policies act with the mean action (no sampling)."""
    progress_bar: Flag = True
    """Show a progress bar over the episode's steps."""


def validate_render(cfg: RenderConfig) -> RenderConfig:
    """Range checks for ``RenderConfig`` (before any env is built); returns ``cfg``."""
    check_scenario(cfg)
    check_field(
        cfg, is_supply_scenario(cfg.scenario), "scenario", f"must be one of {SUPPLY_SCENARIOS} or a scenario file"
    )
    check_field(cfg, cfg.max_cycles > 0, "max_cycles", "must be a positive integer")
    check_field(cfg, cfg.every > 0, "every", "must be a positive integer")
    check_field(cfg, cfg.fps > 0, "fps", "must be a positive number")
    problem = missing_writer(cfg.out)
    if problem is not None:
        raise ConfigError(f"RenderConfig.out {problem}")
    check_field(cfg, "render_mode" not in cfg.env_kwargs, "env_kwargs", "must not set render_mode (it is rgb_array)")
    policy_spec(cfg.policy)
    return cfg


def policy_spec(policy: str) -> str:
    """The ``supply-env evaluate`` policy spec ``policy`` stands for: itself, or a training
    run folder's final ``model.zip``; a one-line `ConfigError` if it is none of them."""
    if policy in SCRIPTED or policy in NAMED_MODELS or is_rllib_spec(policy):
        return policy
    path = Path(policy)
    if path.is_dir():
        if (path / SB3_MODEL).is_file():
            return str(path / SB3_MODEL)
        raise ConfigError(f"RenderConfig.policy: the folder {policy!r} holds no {SB3_MODEL} or RLlib checkpoint")
    if path.suffix != ".zip":
        valid = ", ".join((*SCRIPTED, *NAMED_MODELS))
        raise ConfigError(
            f"RenderConfig.policy: unknown policy {policy!r} (valid: {valid}, a model .zip or a run folder)"
        )
    if not model_path(policy).is_file():
        raise ConfigError(f"RenderConfig.policy: model file {policy!r} does not exist")
    return policy


def parse_args(argv: list[str] | None = None) -> RenderConfig:
    """RenderConfig from the command line."""
    argv = sys.argv[1:] if argv is None else list(argv)
    description = (__doc__ or "").split("\n\n")[0]
    return validate_render(parse_flags(RenderConfig, argv, prog="supply-env render", description=description))


def render(cfg: RenderConfig) -> dict[str, Any]:
    """Roll ``cfg.policy`` out for one episode and write its frames to ``cfg.out``.

    :returns: ``out`` (the path), ``frames``, ``steps``, ``size`` (height, width) and
        ``J_initial``/``J_final`` (the team cost after reset and after the last step).
    """
    from .evaluate import team_cost

    spec = policy_spec(cfg.policy)
    use_torch_friendly_threading()
    entry = resolve_policy(spec, cfg.deterministic)
    check_layout(entry, cfg, "RenderConfig.policy")
    env_kwargs = {**entry.env_kwargs(cfg.env_kwargs), "render_mode": "rgb_array"}
    env = make_parallel_env(cfg.scenario, cfg.max_cycles, "team", env_kwargs, obs_features=entry.obs_features)
    policy = entry.per_env(env, cfg.scenario, cfg.seed, cfg.controller_tau)
    bar = None
    if cfg.progress_bar:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.max_cycles, desc=f"render {policy_labels([spec])[0]}", unit="step")
    steps = 0
    try:
        observations, infos = env.reset(seed=cfg.seed)
        if hasattr(policy, "reset"):
            policy.reset(cfg.seed)
        costs = [team_cost(infos)]
        with VideoWriter(cfg.out, fps=cfg.fps) as video:
            video.append(env.render())
            while env.agents:
                observations, rewards, _, _, infos = env.step(policy(observations))
                costs.append(team_cost(infos, rewards))
                steps += 1
                if bar is not None:
                    bar.update()
                if steps % cfg.every == 0 or not env.agents:
                    video.append(env.render())
    finally:
        if bar is not None:
            bar.close()
        env.close()
    return {
        "out": cfg.out,
        "frames": video.frames,
        "steps": steps,
        "size": video.size,
        "J_initial": costs[0],
        "J_final": costs[-1],
    }


def main(argv: list[str] | None = None) -> int:
    """Console entry point (``supply-env render ...``); returns the exit status."""
    cfg = parse_args(argv)
    result = render(cfg)
    height, width = result["size"]
    print(
        f"{result['out']}: {result['frames']} frames of {width}x{height} at {cfg.fps:g} fps, "
        f"{result['steps']} steps, J {result['J_initial']:.4g} -> {result['J_final']:.4g}"
    )
    return 0


if __name__ == "__main__":  # through the console script's error handling (one line, exit 2)
    from supply_env.cli import main as cli_main

    raise SystemExit(cli_main(["render", *sys.argv[1:]]))
