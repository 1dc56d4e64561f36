"""The ``supply-env`` console script: ``supply-env COMMAND [...]`` for the commands of `COMMANDS`.

A command's module is imported only when it is chosen, so ``supply-env reproduce`` never imports
torch. Every command's options are a dataclass parsed by tyro (`supply_env.utils.flags`). Errors
in what the user gave (a misspelt flag or command, with a suggestion; a bad value or type; a
file that cannot be read or written; a missing optional dependency) are one line on stderr and
exit status 2, never a traceback (``SUPPLY_ENV_TRACEBACK=1`` shows it). Messages name the flag
(``--gamma``), not the config field (``TrainConfig.gamma``).
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import os
import re
import sys

__all__ = ["main", "COMMANDS"]

#: subcommand -> (module with a ``main(argv) -> int | None``, one-line help)
COMMANDS = {
    "reproduce": ("supply_env.baselines.reproduce", "reproduce the paper's Figs. 1-4"),
    "train": ("supply_env.training.train", "train an RL policy on the environment"),
    "evaluate": ("supply_env.training.evaluate", "evaluate trained policies against the baselines"),
    "render": ("supply_env.training.render", "record one episode of a policy as a GIF or mp4"),
    "warmup": ("supply_env.maths.warmup", "compile the numba kernels now (once per install, 1-2 min of CPU)"),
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
    from supply_env import __version__

    parser.add_argument("--version", action="version", version=f"supply-env {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``argv`` (default ``sys.argv[1:]``) to a subcommand; returns its exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _parser()
    if not argv or argv[0] in ("-h", "--help", "--version"):
        parser.parse_args(argv)  # prints the help or the version (or that a command is needed) and exits
        return 2
    if argv[0] not in COMMANDS:
        known = ("--help", "--version") if argv[0].startswith("-") else tuple(COMMANDS)
        close = difflib.get_close_matches(argv[0], known, n=1)
        hint = f"; did you mean {close[0]}?" if close else ""
        what = "flag" if argv[0].startswith("-") else "command"
        _fail("", f"error: unknown {what} {argv[0]}{hint} (commands: {', '.join(COMMANDS)})")
        return 2
    command = argv[0]
    module_name, _ = COMMANDS[command]
    try:
        if not {"-h", "--help"} & set(argv):
            from supply_env.maths.warmup import notice_if_cold

            notice_if_cold()  # first on stderr, before the command's imports and any compiling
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


#: ``TrainConfig.n_envs`` / ``EvalConfig.policies`` / ``RenderConfig.out`` in a message: the field as the config names
#: it (right for Python callers); on the command line it is the flag ``--n-envs``
_FIELD = re.compile(r"\b(?:Train|Eval|Render)Config\.(\w+)")
_CLASS = re.compile(r"\b(?:Train|Eval|Render)Config: ")


def as_flags(message: str) -> str:
    """``message`` with config fields written as the flags that set them."""
    message = _FIELD.sub(lambda m: "--" + m.group(1).replace("_", "-"), message)
    return _CLASS.sub("", message)


def _fail(command: str, message: str) -> None:
    """One line on stderr."""
    prefix = f"supply-env {command}: " if command else "supply-env: "
    print(prefix + " ".join(as_flags(message).split()), file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
