"""rcrid: robust-control-relevant identification of precision motion systems.

Each verb lives in its own module ``rcrid_nodes.cli.<verb>`` with
``add_arguments(parser)`` and ``run(args) -> int``; the first line of the module
docstring is the verb's help text (as in ros2cli).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings
from typing import Any

from rcrid_nodes.errors import PlausibilityWarning

#: Verb name -> module under rcrid_nodes.cli.
VERBS: dict[str, str] = {
    "experiment": "experiment",
    "analyze": "analyze",
    "design-validation": "design_validation",
    "run": "run",
    "report": "report",
    "table1": "table1",
    "demo": "demo",
    "synthesize": "synthesize",
    "evaluate": "evaluate",
    "iterate": "iterate",
}


def build_parser() -> argparse.ArgumentParser:
    """Build the ``rcrid`` argument parser with one sub-parser per available verb."""
    parser = argparse.ArgumentParser(
        prog="rcrid",
        description=__doc__.splitlines()[0],
    )
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for verb, module_name in VERBS.items():
        try:
            module = importlib.import_module(f"rcrid_nodes.cli.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"rcrid_nodes.cli.{module_name}":
                continue  # verb not built yet
            raise
        doc = (module.__doc__ or verb).strip()
        p = sub.add_parser(verb, help=doc.splitlines()[0], description=doc)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def _format_warning(message: Warning | str, category: type[Warning], filename: str,
                    lineno: int, line: str | None = None, *, default: Any = None) -> str:
    """``rcrid: warning: ...`` for a :class:`PlausibilityWarning`, Python's format otherwise."""
    if issubclass(category, PlausibilityWarning):
        return f"rcrid: warning: {message}\n"
    return default(message, category, filename, lineno, line)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``rcrid`` console script.

    A :class:`~rcrid_nodes.errors.PlausibilityWarning` (e.g. a plan exciting 6.7 MN) is
    shown on stderr as ``rcrid: warning: ...`` every time it is raised; it does not change
    the exit status.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    default_format = warnings.formatwarning
    with warnings.catch_warnings():
        warnings.simplefilter("always", PlausibilityWarning)
        warnings.formatwarning = (
            lambda *a, **k: _format_warning(*a, **k, default=default_format))
        try:
            return int(args._run(args) or 0)
        except KeyboardInterrupt:
            print("rcrid: interrupted", file=sys.stderr)
            return 130
        finally:
            warnings.formatwarning = default_format


if __name__ == "__main__":
    sys.exit(main())
