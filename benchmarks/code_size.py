"""Lines of `supply_env/` + `training/` (every tracked .py file), like for like with a base commit.

Issue 22 asks for the package to be at least 800 lines shorter than at 9d4be70 "with every feature
kept". Later issues added features (24: any-team observations and the set policy; 25: BenchMARL;
26: RLlib fault tolerance, bounded input files, model trust; 27: render, first-use notices,
evaluate's defaults, training's progress lines). This script counts every line at HEAD and the
lines `git blame -w -M -C` still attributes to those feature commits (`FEATURE_COMMITS`); the
difference is the like-for-like figure. Rewriting a feature line moves its blame to the new
commit, so the figure can only over-count, never under-count. Needs the git history (a full
clone). Usage: python benchmarks/code_size.py [--files]
"""

from __future__ import annotations

import subprocess
import sys

BASE = "9d4be70"

#: The commits after BASE that added a feature of another issue (subject, issue).
FEATURE_COMMITS = {
    "3676b06": "envs: comm_radius, demand_slots and hidden_capacity observation options (24)",
    "5c361c4": "training: a permutation-invariant set policy (24)",
    "89a442a": "Refuse the centroid feature under hidden_capacity (24)",
    "e1e2fd9": "Gym env docstring: list comm_radius, demand_slots, hidden_capacity (24)",
    "3500be8": "ParallelEnv docstring: the observation table names demand_slots (24)",
    "e837c1d": "set_policy: cite docs/maths.md (24)",
    "fe9201e": "scenarios: the mixed family, N 4-32, M 1-4 (24)",
    "3495a8d": "supply_env.benchmarl: BenchMARL tasks (25)",
    "22e4640": "evaluate: benchmarl:<checkpoint.pt> as a policy spec (25)",
    "8358953": "rllib: explicit fault tolerance, counted losses (26)",
    "4bab337": "rllib: the Ray guard spares itself (26)",
    "ae113c3": "files: bounded YAML/JSON loaders for every input document (26)",
    "72af1b3": "files: YAML limits checked on libyaml's events (26)",
    "1b74cbe": "files: the two YAML passes written as two (26)",
    "fb5a542": "training: run-folder YAML/JSON through the bounded loaders (26)",
    "d018a5b": "model files: digests checked on load; models without pickle (26)",
    "8be06bd": "saves: write the .npz statistics and the network description (26)",
    "ce9b793": "model_files: the weights-only model has its spaces (26)",
    "4eada58": "model_files: pyright-clean statistics loading (26)",
    "07c08cd": "model files: a loaded policy builds no optimiser (26)",
    "b9247ab": "digests: RLlib and BenchMARL checkpoints use sha256_file (26)",
    "8358c81": "sb3: a Ctrl-C while a checkpoint is written waits for it (27)",
    "1afbdb9": "render: a GIF or mp4 of one episode of any policy (27)",
    "684bed6": "train: say what is learned, no library warnings, Ctrl-C keeps work (27)",
    "a471032": "evaluate: defaults fit the scenario, one tau per controller (27)",
    "34d2778": "evaluate: refuse an occupied --out-dir before loading any model (27)",
    "6cbbce5": "first use: the compile notice without importing numba (27)",
    "41f7cd7": "first use: a read-only package folder asks numba for its cache (27)",
    "b0e8206": "warmup: compile both drivers of the engine (27)",
    "dd24c06": "cli: --version, a suggestion for a misspelt command (27)",
    "2248055": "cli: a misspelt top-level flag is one line (27)",
}


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], capture_output=True, text=True, check=True).stdout


def _files(rev: str) -> list[str]:
    names = _git("ls-tree", "-r", "--name-only", rev, "--", "supply_env", "training").split()
    return [n for n in names if n.endswith(".py")]


def main() -> None:
    base_total = sum(len(_git("show", f"{BASE}:{f}").splitlines()) for f in _files(BASE))
    features = {_git("rev-parse", c).strip() for c in FEATURE_COMMITS}
    per: dict[str, tuple[int, int]] = {}
    for f in _files("HEAD"):
        lines = feature = 0
        commit = ""
        for row in _git("blame", "-w", "-M", "-C", "--line-porcelain", "HEAD", "--", f).splitlines():
            if row.startswith("\t"):
                lines += 1
                feature += commit in features
            elif len(row) > 41 and row[40] == " " and all(c in "0123456789abcdef" for c in row[:40]):
                commit = row[:40]
        per[f] = (lines, feature)
    total = sum(n for n, _ in per.values())
    feature = sum(k for _, k in per.values())
    print(f"at {BASE}: {base_total} lines")
    print(f"at HEAD:    {total} lines, of which {feature} from the {len(FEATURE_COMMITS)} feature commits")
    print(f"like for like: {total - feature} ({total - feature - base_total:+d} against {BASE})")
    if "--files" in sys.argv:
        for f, (n, k) in sorted(per.items(), key=lambda item: item[1][1] - item[1][0]):
            print(f"{n - k:6d} of {n:6d}  {f}")


if __name__ == "__main__":
    main()
