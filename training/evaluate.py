"""Evaluate learned and scripted policies on the same seeded episodes, and compare them.

    supply-env evaluate --policies default qp qp-hidden lloyd stationary random --episodes 50
    supply-env evaluate --policies runs/<run>/model.zip qp --scenario paper1 --seed 10000

Policies (any list, in any order):

* a trained model ``.zip`` (its ``.vecnormalize.pkl`` and ``.json`` beside it are used: the
  observation statistics, and the env keywords it was trained with), or ``default`` for the
  committed model ``training/models/paper1_ppo.zip``;
* ``qp`` / ``qp-hidden`` -- the paper's QP controller with known / hidden capacities;
* ``lloyd``, ``stationary``, ``random`` -- the scripted baselines of ``supply_env.policies``.

Episode ``e`` of every policy is reset with ``seed + e``, so all policies face the same drawn
scenarios (the initial cost J of each episode is checked to agree across policies). The
defaults (seeds 10000, 10001, ...) are disjoint from the training seeds (0 .. n_envs-1).

Outputs in ``out_dir``: ``episodes.csv`` (one row per policy and episode), ``summary.csv`` and
``results.md`` (the table below, also printed), ``boxplot.png`` (final J per policy, log
scale) and ``config.yaml`` + ``command.txt``. Table columns:

* final J -- the paper's team cost (eq. 9, true capacities) after the last step: median and
  quartiles over episodes;
* mean J -- the cost averaged over the episode's steps (0 .. max_cycles), median over episodes;
* win rate vs <ref> -- fraction of episodes whose final J is lower than the reference
  policy's (``qp`` if evaluated, else the first policy) on the same episode; ties count 1/2.
"""

from __future__ import annotations

import csv
import hashlib
import json
import pickle
import shlex
import sys
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from supply_env.training.config import SUPPLY_SCENARIOS, ConfigError, EvalConfig, parse, to_dict, validate_eval
from supply_env.training.envs import make_parallel_env

SCRIPTED = ("qp", "qp-hidden", "lloyd", "stationary", "random")
"""Names of the scripted policies."""

DEFAULT_MODEL = "paper1_ppo.zip"
"""File name of the committed model in training/models/ (the policy name ``default``)."""

COST_INFO_KEYS = ("team_cost", "total_cost", "J")
"""Per-agent ``info`` keys searched (in order) for the team cost J."""


def parse_args(argv: list[str] | None = None) -> EvalConfig:
    """EvalConfig from the command line."""
    return validate_eval(parse(EvalConfig, argv, prog="supply-env evaluate", description=__doc__.split("\n\n")[0]))


# --------------------------------------------------------------------------------------------
# policies: callables observations-dict -> actions-dict
# --------------------------------------------------------------------------------------------
def default_model_path() -> Path:
    """Path of the committed model (installed as package data of supply_env.training)."""
    return Path(str(resources.files("supply_env.training").joinpath("models", DEFAULT_MODEL)))


class ModelPolicy:
    """A saved SB3 PPO model acting for every robot with shared parameters.

    Observations are normalised with the saved ``VecNormalize`` statistics (frozen), exactly as
    in training; ``deterministic`` uses the Gaussian's mean action.
    """

    def __init__(self, path: str | Path, deterministic: bool = True):
        from stable_baselines3 import PPO

        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"EvalConfig.policies: model file {str(path)!r} does not exist")
        stem = path.with_suffix("")
        self.path = path
        self.model = PPO.load(str(path), device="cpu")
        self.deterministic = deterministic
        self.vecnorm = None
        vecnorm_path = Path(str(stem) + ".vecnormalize.pkl")
        if vecnorm_path.is_file():
            with open(vecnorm_path, "rb") as fh:
                self.vecnorm = pickle.load(fh)  # SB3's own format (VecNormalize.save pickles itself)
            self.vecnorm.training = False
        meta_path = Path(str(stem) + ".json")
        self.meta: dict[str, Any] = json.loads(meta_path.read_text()) if meta_path.is_file() else {}

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        agents = list(observations)
        if not agents:
            return {}
        x = np.stack([np.asarray(observations[a], dtype=np.float32) for a in agents])
        if self.vecnorm is not None:
            x = self.vecnorm.normalize_obs(x)
        actions, _ = self.model.predict(x, deterministic=self.deterministic)
        return {agent: actions[i] for i, agent in enumerate(agents)}


class _SampledRandomPolicy:
    """Uniform random actions from a seeded generator (for envs without supply_env.policies)."""

    def __init__(self, env: Any, seed: int):
        self.env = env
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = {}
        for agent in observations:
            space = self.env.action_space(agent)
            out[agent] = self.rng.uniform(space.low, space.high).astype(space.dtype)
        return out


def make_scripted(name: str, env: Any, scenario: str, seed: int, tau: float | None = None) -> Any:
    """A scripted policy (callable obs-dict -> action-dict) bound to ``env``; ``tau`` is the
    controllers' quadrature accuracy (None: ``supply_env.coverage.evaluate``'s default)."""
    if scenario not in SUPPLY_SCENARIOS:
        if name == "random":
            return _SampledRandomPolicy(env, seed)
        raise ConfigError(f"EvalConfig.policies: {name!r} is only available for {SUPPLY_SCENARIOS}, not {scenario!r}")
    from supply_env import policies

    if name == "qp":
        return policies.QPPolicy(env, hidden_capacity=False, tau=tau)
    if name == "qp-hidden":
        return policies.QPPolicy(env, hidden_capacity=True, tau=tau)
    if name == "lloyd":
        return policies.LloydPolicy(env, tau=tau)
    if name == "stationary":
        return policies.StationaryPolicy(env)
    if name == "random":
        return policies.RandomPolicy(env, seed=seed)
    raise ConfigError(f"EvalConfig.policies: unknown policy {name!r}")


def policy_label(spec: str) -> str:
    """Table label: the scripted name, or ``ppo:<file stem>`` for a model."""
    if spec in SCRIPTED:
        return spec
    path = default_model_path() if spec == "default" else Path(spec)
    return f"ppo:{path.stem}"


# --------------------------------------------------------------------------------------------
# rollouts
# --------------------------------------------------------------------------------------------
def team_cost(infos: dict[str, dict], rewards: dict[str, float] | None = None) -> float:
    """Team cost J from the per-agent infos (every robot reports the same J).

    Envs without a cost in ``info`` (the MPE2 plumbing check) fall back to minus the mean
    reward of the step (NaN at reset, where there is no reward)."""
    for info in infos.values():
        for key in COST_INFO_KEYS:
            if key in info:
                return float(info[key])
    if rewards:
        return -float(np.mean(list(rewards.values())))
    return float("nan")


def run_episode(env: Any, policy: Any, seed: int) -> dict[str, Any]:
    """Roll ``policy`` out for one episode reset with ``seed``; return the cost trace summary."""
    observations, infos = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(seed)  # scripted randomness (RandomPolicy) drawn from the episode's seed
    team_size = sum(bool(infos.get(a, {}).get("present", True)) for a in env.agents)  # fixed roster: absent ones
    costs = [team_cost(infos)]
    while env.agents:
        actions = policy(observations)
        observations, rewards, _, _, infos = env.step(actions)
        costs.append(team_cost(infos, rewards))
    trace = np.array(costs, dtype=np.float64)
    return {
        "seed": seed,
        "num_robots": team_size,
        "steps": len(costs) - 1,
        "J_initial": float(trace[0]),
        "J_final": float(trace[-1]),
        "J_mean": float(np.nanmean(trace)) if np.isfinite(trace).any() else float("nan"),
    }


EVAL_ONLY_KWARGS = ("tau",)
"""Env keywords that do not change the observation layout and are set by the evaluation, not
the model: the quadrature accuracy (training may use a coarser one for speed; J is reported
at the evaluation's accuracy for every policy alike)."""


def model_env_kwargs(meta: dict[str, Any], cfg: EvalConfig) -> dict[str, Any]:
    """Env keywords for evaluating a model: its training ones (the observation layout, e.g.
    ``num_neighbours``) minus `EVAL_ONLY_KWARGS`, then the evaluation's ``env_kwargs``. The
    reward does not matter (J is read from ``info``)."""
    trained = {k: v for k, v in meta.get("env_kwargs", {}).items() if k not in EVAL_ONLY_KWARGS}
    return {**trained, **cfg.env_kwargs}


def evaluate_policy(spec: str, cfg: EvalConfig, progress: Any = None, on_episode: Any = None) -> list[dict[str, Any]]:
    """All ``cfg.episodes`` episodes of one policy (``on_episode(row)`` is called after each)."""
    if spec in SCRIPTED:
        env = make_parallel_env(cfg.scenario, cfg.max_cycles, "team", cfg.env_kwargs)
        tau = getattr(env.unwrapped, "tau", None) if cfg.controller_tau is None else cfg.controller_tau
        policy = make_scripted(spec, env, cfg.scenario, cfg.seed, tau)
    else:
        policy = ModelPolicy(default_model_path() if spec == "default" else spec, deterministic=cfg.deterministic)
        trained_on = policy.meta.get("scenario", cfg.scenario)
        if trained_on != cfg.scenario:
            print(f"note: {spec} was trained on {trained_on!r}, evaluated on {cfg.scenario!r}", file=sys.stderr)
        env = make_parallel_env(cfg.scenario, cfg.max_cycles, "team", model_env_kwargs(policy.meta, cfg))
    rows = []
    for e in range(cfg.episodes):
        row = run_episode(env, policy, cfg.seed + e)
        rows.append({"policy": policy_label(spec), "episode": e, **row})
        if on_episode is not None:
            on_episode(rows[-1])
        if progress is not None:
            progress.update(1)
    env.close()
    return rows


# --------------------------------------------------------------------------------------------
# summary table and box plot
# --------------------------------------------------------------------------------------------
def summarise(rows: list[dict[str, Any]], labels: list[str]) -> tuple[list[dict[str, Any]], str]:
    """Per-policy statistics, and the name of the reference policy of the win rates."""
    reference = "qp" if "qp" in labels else labels[0]
    by = {label: sorted((r for r in rows if r["policy"] == label), key=lambda r: r["episode"]) for label in labels}
    ref_final = np.array([r["J_final"] for r in by[reference]])
    summary = []
    for label in labels:
        final = np.array([r["J_final"] for r in by[label]])
        mean = np.array([r["J_mean"] for r in by[label]])
        wins = np.where(final < ref_final, 1.0, np.where(final == ref_final, 0.5, 0.0))
        q1, med, q3 = np.percentile(final, [25, 50, 75])
        summary.append(
            {
                "policy": label,
                "episodes": len(final),
                "final_J_median": med,
                "final_J_q1": q1,
                "final_J_q3": q3,
                "mean_J_median": float(np.median(mean)),
                f"win_rate_vs_{reference}": float(wins.mean()),
            }
        )
    return summary, reference


def markdown_table(summary: list[dict[str, Any]], reference: str, cfg: EvalConfig) -> str:
    """The summary as a Markdown table with its settings in a caption line."""
    lines = [
        f"{cfg.scenario}, {cfg.episodes} episodes (seeds {cfg.seed}..{cfg.seed + cfg.episodes - 1}), "
        f"{cfg.max_cycles} steps; J = team cost (eq. 9, true capacities)",
        "",
        f"| policy | final J median | final J Q1 | final J Q3 | mean J over episode (median) | win rate vs {reference} |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for s in summary:
        lines.append(
            f"| {s['policy']} | {s['final_J_median']:.4g} | {s['final_J_q1']:.4g} | {s['final_J_q3']:.4g} "
            f"| {s['mean_J_median']:.4g} | {s[f'win_rate_vs_{reference}']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def box_plot(rows: list[dict[str, Any]], labels: list[str], out_png: Path, title: str) -> Path:
    """Box plot of the final J per policy (log scale, as the paper's Fig. 2)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = [[r["J_final"] for r in rows if r["policy"] == label] for label in labels]
    fig, ax = plt.subplots(figsize=(1.4 * len(labels) + 2, 4.2), constrained_layout=True)
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(labels) + 1), labels, rotation=20)
    if all(np.all(np.asarray(d) > 0) for d in data):
        ax.set_yscale("log")
    ax.set_ylabel("final team cost J")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return out_png


def check_same_episodes(rows: list[dict[str, Any]], labels: list[str]) -> None:
    """Warn if two policies did not start from the same scenario (initial J or team size differ)."""
    first = {r["episode"]: r for r in rows if r["policy"] == labels[0]}
    for r in rows:
        f = first[r["episode"]]
        same_size = r["num_robots"] == f["num_robots"]
        same_cost = np.isclose(r["J_initial"], f["J_initial"], rtol=1e-4, equal_nan=True)  # env accuracy
        if not (same_size and same_cost):
            print(
                f"warning: episode {r['episode']}: {r['policy']} started from a different state than "
                f"{labels[0]} (N {r['num_robots']} vs {f['num_robots']}, J0 {r['J_initial']:.6g} vs "
                f"{f['J_initial']:.6g})",
                file=sys.stderr,
            )


REUSE_KEYS = ("scenario", "max_cycles", "env_kwargs", "controller_tau", "deterministic")
"""Settings that must agree for an earlier evaluation's episodes to be reused. Rows are
matched by their reset seed (episode e of this evaluation is seed ``seed + e``), so parts of
longer, shorter, unfinished or offset evaluations combine."""

EPISODE_FIELDS = ("policy", "episode", "seed", "num_robots", "steps", "J_initial", "J_final", "J_mean")
"""Columns of episodes.csv (written episode by episode, so an interrupted evaluation keeps its rows)."""


def model_digests(cfg: EvalConfig) -> dict[str, str]:
    """label -> sha256 of the model file, for every model policy of ``cfg``."""
    digests = {}
    for spec in cfg.policies:
        if spec not in SCRIPTED:
            path = default_model_path() if spec == "default" else Path(spec)
            if path.is_file():
                digests[policy_label(spec)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return digests


def reusable_rows(cfg: EvalConfig) -> dict[str, list[dict[str, Any]]]:
    """Episodes of the ``cfg.reuse`` folders whose settings match ``cfg``: scripted policies by
    name, models only if the model file's sha256 is the one recorded there (models.json)."""
    found: dict[str, list[dict[str, Any]]] = {}
    digests = model_digests(cfg)
    labels = {policy_label(spec) for spec in cfg.policies}
    for folder in map(Path, cfg.reuse):
        if not (folder / "config.yaml").is_file() or not (folder / "episodes.csv").is_file():
            raise ConfigError(f"EvalConfig.reuse: {str(folder)!r} has no config.yaml + episodes.csv")
        old = yaml.safe_load((folder / "config.yaml").read_text())
        mismatch = [k for k in REUSE_KEYS if old.get(k) != getattr(cfg, k)]
        if mismatch:
            print(f"note: not reusing {folder} (different {', '.join(mismatch)})", file=sys.stderr)
            continue
        old_digests = json.loads((folder / "models.json").read_text()) if (folder / "models.json").is_file() else {}
        with open(folder / "episodes.csv", newline="") as fh:
            for row in csv.DictReader(fh):
                label = row["policy"]
                same_model = label in digests and old_digests.get(label) == digests[label]
                episode = int(row["seed"]) - cfg.seed
                if label in labels and (label in SCRIPTED or same_model) and 0 <= episode < cfg.episodes:
                    typed: dict[str, Any] = {k: (v if k == "policy" else float(v)) for k, v in row.items()}
                    for k in ("seed", "num_robots", "steps"):
                        typed[k] = int(typed[k])
                    typed["episode"] = episode
                    found.setdefault(label, []).append(typed)
    return found


def evaluate(cfg: EvalConfig, command: str = "") -> tuple[list[dict[str, Any]], str]:
    """Run every policy of ``cfg``, write the outputs, and return (summary, markdown table)."""
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
    (out_dir / "command.txt").write_text(f"{command or shlex.join(sys.argv)}\n")
    (out_dir / "models.json").write_text(json.dumps(model_digests(cfg), indent=2) + "\n")

    labels = [policy_label(spec) for spec in cfg.policies]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"EvalConfig.policies: duplicate policy in {cfg.policies!r}")
    progress = None
    if cfg.progress_bar:
        from tqdm.auto import tqdm

        progress = tqdm(total=len(cfg.policies) * cfg.episodes, desc="episodes", unit="ep")
    rows: list[dict[str, Any]] = []
    reused = reusable_rows(cfg)
    with open(out_dir / "episodes.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(EPISODE_FIELDS))
        writer.writeheader()

        def write(row: dict[str, Any]) -> None:
            writer.writerow(row)
            fh.flush()

        for spec in cfg.policies:
            episodes = {r["episode"]: r for r in reused.get(policy_label(spec), [])}
            if len(episodes) == cfg.episodes:
                print(f"note: reusing the {cfg.episodes} episodes of {spec!r} from {cfg.reuse}", file=sys.stderr)
                for e in range(cfg.episodes):
                    rows.append(episodes[e])
                    write(episodes[e])
                if progress is not None:
                    progress.update(cfg.episodes)
                continue
            rows.extend(evaluate_policy(spec, cfg, progress, on_episode=write))
    if progress is not None:
        progress.close()
    check_same_episodes(rows, labels)
    summary, reference = summarise(rows, labels)
    with open(out_dir / "summary.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(summary[0]))
        writer.writeheader()
        writer.writerows(summary)
    table = markdown_table(summary, reference, cfg)
    (out_dir / "results.md").write_text(table)
    box_plot(
        rows,
        labels,
        out_dir / "boxplot.png",
        f"{cfg.scenario}: final J over {cfg.episodes} seeded episodes ({cfg.max_cycles} steps)",
    )
    return summary, table


def main(argv: list[str] | None = None) -> int:
    """Console entry point (``supply-env evaluate ...``); returns the exit status."""
    cfg = parse_args(argv)
    command = shlex.join(["supply-env", "evaluate", *(sys.argv[1:] if argv is None else argv)])
    _, table = evaluate(cfg, command=command)
    print(table)
    print(f"outputs: {cfg.out_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
