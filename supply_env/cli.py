"""The ``supply-env`` console script.

Subcommands (each takes its own ``--help``)::

    supply-env reproduce [...]   # the paper's experiments (supply_env.baselines.reproduce)
    supply-env train [...]       # RL training (supply_env.training.train)
    supply-env evaluate [...]    # evaluation of trained policies (supply_env.training.evaluate)
    supply-env warmup            # compile the numba kernels ahead of first use (supply_env.warmup)

Each subcommand's module is imported only when it is chosen, so ``supply-env reproduce``
never imports torch.

Errors in what the user gave (a bad value or type, a file that cannot be read or written, a
missing optional dependency) are one line on stderr and exit status 2, never a traceback;
set ``SUPPLY_ENV_TRACEBACK=1`` to see the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

__all__ = ["main", "COMMANDS"]

#: subcommand -> (module with a ``main(argv) -> int | None``, one-line help)
COMMANDS = {
    "reproduce": ("supply_env.baselines.reproduce", "reproduce the paper's Figs. 1-4"),
    "train": ("supply_env.training.train", "train an RL policy on the environment"),
    "evaluate": ("supply_env.training.evaluate", "evaluate trained policies against the baselines"),
    "warmup": ("supply_env.warmup", "compile the numba kernels now (once per install, ~20 s)"),
}


#: top-level module -> the extra of pyproject.toml that installs it
EXTRAS = {
    "yaml": "train",
    "torch": "train",
    "stable_baselines3": "train",
    "tensorboard": "train",
    "rich": "train",
    "cloudpickle": "train",
    "mpe2": "bench",
    "moviepy": "video",
    "ray": "rllib",
}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="supply-env",
        description="Heterogeneous supply-constrained coverage (Coffey & Pierson).",
        epilog="Run 'supply-env COMMAND --help' for a command's options.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``argv`` (default ``sys.argv[1:]``) to a subcommand; returns its exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _parser()
    if not argv or argv[0] not in COMMANDS:
        parser.parse_args(argv)  # prints help / the error for an unknown command and exits
        return 2
    command = argv[0]
    module_name, _ = COMMANDS[command]
    try:
        module = importlib.import_module(module_name)
        status = module.main(argv[1:])
    except ModuleNotFoundError as error:
        top = (error.name or "").split(".")[0]
        if top not in EXTRAS or os.environ.get("SUPPLY_ENV_TRACEBACK"):
            raise
        extra = EXTRAS[top]
        _fail(command, f"needs the '{extra}' extra (no module named {top!r}): pip install 'supply_env[{extra}]'")
        return 2
    except (ValueError, TypeError, OSError) as error:
        if os.environ.get("SUPPLY_ENV_TRACEBACK"):
            raise
        _fail(command, f"error: {error}")
        return 2
    except KeyboardInterrupt:
        _fail(command, "interrupted")
        return 130
    return int(status or 0)


def _fail(command: str, message: str) -> None:
    """One line on stderr."""
    print(f"supply-env {command}: " + " ".join(message.split()), file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
