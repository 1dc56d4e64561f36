"""How fast the bounded readers refuse (or read) the worst input files, with both YAML parsers.

`supply_env.problem.scenario_files.load_scenario` reads scenario files through
`supply_env.utils.files.load_yaml_bounded`, whose limits (size, aliases, depth, node count) hold
before anything large is built; `tests/test_scenario_files.py` checks each refusal's message
and its memory under a cap, this measures its time. Cases: the largest documents each limit
lets through or refuses first (a file 1 byte over the size limit; a flow list one node over
the node limit; a valid document at the node limit, which the Scenario then refuses for its
row count; the Scenario's robot limit plus one; an alias bomb; nesting past the depth limit).
Each is timed ``--repeats`` times with PyYAML's libyaml parser and with its pure-Python one
(what a PyYAML without libyaml uses); the table gives the median, and the exit status is 1
if a libyaml median exceeds ``--budget-s``.

    python benchmarks/bench_input_files.py [--repeats 5] [--budget-s 1]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import yaml
from yaml.events import CollectionStartEvent, ScalarEvent

from supply_env.problem.scenario import MAX_ROBOTS
from supply_env.problem.scenario_files import load_scenario
from supply_env.utils import files

HEADER = (
    "region: [[0, 0], [1, 0], [1, 1], [0, 1]]\ndemand_locations: [[0.5, 0.5]]\ndemands: [[1.0, 1.0]]\n"
    "positions: [[0.5, 0.5]]\n"
)
HEADER_NODES = sum(isinstance(e, (ScalarEvent, CollectionStartEvent)) for e in yaml.parse(HEADER))


def cases() -> dict[str, str]:
    """name -> the text of a scenario file."""
    # the supplies key and its list, then 3 nodes a `- [1.0, 1.0]` row
    rows_at_limit = (files.MAX_INPUT_NODES - HEADER_NODES - 2) // 3
    bomb = ['l0: &l0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    bomb += [f"l{k}: &l{k} [" + ",".join([f"*l{k - 1}"] * 9) + "]" for k in range(1, 9)]
    return {
        "size limit + 1 byte": HEADER + "#" * (files.MAX_INPUT_BYTES - len(HEADER)) + "\n",
        "node limit + 1 (flow list)": "region: [" + "0," * files.MAX_INPUT_NODES + "0]\n",
        f"{rows_at_limit} supply rows (at the node limit)": HEADER + "supplies:\n" + "- [1.0, 1.0]\n" * rows_at_limit,
        f"{MAX_ROBOTS + 1} supply rows (robot limit + 1)": HEADER + "supplies:\n" + "- [1.0, 1.0]\n" * (MAX_ROBOTS + 1),
        "alias bomb (9^9 strings)": "\n".join(bomb) + "\nregion: *l8\n",
        "nesting 500 deep": "region: " + "[" * 500 + "]" * 500 + "\n",
    }


def time_case(path: Path, repeats: int) -> tuple[float, str]:
    """(median seconds, the outcome's first words) of `load_scenario(path)`."""
    times, outcome = [], ""
    for _ in range(repeats):
        start = time.perf_counter()
        try:
            load_scenario(path)
            outcome = "loaded"
        except (ValueError, TypeError) as error:
            outcome = str(error).split(": ", 1)[-1][:70]
        times.append(time.perf_counter() - start)
    return statistics.median(times), outcome


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--budget-s", type=float, default=1.0)
    args = parser.parse_args(argv)
    folder = Path(tempfile.mkdtemp())
    paths = {}
    for k, (name, text) in enumerate(cases().items()):
        paths[name] = folder / f"case{k}.yaml"
        paths[name].write_text(text)
    results = {}
    for parser_name in ("libyaml", "pure Python"):
        if parser_name == "pure Python":
            del yaml.CSafeLoader  # what a PyYAML without libyaml has
        files._bounded_loader.cache_clear()
        for name, path in paths.items():
            results[name, parser_name] = time_case(path, args.repeats)
    print("| file | bytes | libyaml (s) | pure Python (s) | outcome |\n| --- | ---: | ---: | ---: | --- |")
    for name, path in paths.items():
        fast, outcome = results[name, "libyaml"]
        slow, _ = results[name, "pure Python"]
        print(f"| {name} | {path.stat().st_size} | {fast:.3f} | {slow:.3f} | {outcome} |")
    worst = max(results[name, "libyaml"][0] for name in paths)
    print(f"\nslowest with libyaml: {worst:.3f} s (budget {args.budget_s} s)")
    return 0 if worst <= args.budget_s else 1


if __name__ == "__main__":
    sys.exit(main())
