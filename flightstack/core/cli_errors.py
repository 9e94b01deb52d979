"""One line, exit 2, for the bad input a console script meets; never a traceback for it.

Why one place: every console script gets files and values from a person (a config, a ``--set``,
a model, a policy, a log), and each way such input can be wrong surfaces as one of a few
exception types deep in a loader (a missing file, a zip that is not a model, a TOML value out of
range). ``run_cli`` turns those into ``<prog>: <what is wrong, naming the file or argument>`` on
stderr and exit 2, the way argparse treats its own errors. Anything else is a bug and keeps its
traceback.
"""

from __future__ import annotations

import sys
import zipfile
from typing import Callable, Sequence

from flightstack.core.errors import ConfigError

__all__ = ["INPUT_ERRORS", "run_cli", "one_line"]

#: what the loaders raise for input that is missing, of the wrong type or cut short
INPUT_ERRORS: tuple[type[BaseException], ...] = (ConfigError, OSError, ValueError, KeyError, EOFError,
                                                 zipfile.BadZipFile)


def one_line(exc: BaseException) -> str:
    """The exception as one line (its type when the message does not say what it is)."""
    text = " ".join(str(exc).split())
    if isinstance(exc, KeyError) or not text:
        text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text


def run_cli(prog: str, main: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None = None) -> int:
    """``main(argv)``, with the input errors (and a ``SystemExit`` carrying a message, as
    ``overrides.parse_sets`` raises for a malformed ``--set``) as one line and exit 2."""
    try:
        return main(argv)
    except SystemExit as exc:
        if isinstance(exc.code, str):
            print(_prefixed(prog, exc.code), file=sys.stderr)
            return 2
        raise
    except INPUT_ERRORS as exc:
        print(_prefixed(prog, one_line(exc)), file=sys.stderr)
        return 2


def _prefixed(prog: str, text: str) -> str:
    return text if text.startswith(f"{prog}:") else f"{prog}: {text}"
