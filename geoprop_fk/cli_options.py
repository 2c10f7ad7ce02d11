"""Command-line options from rows, so a parser reads as a table (``geoprop-fk`` and its subcommands)."""

from __future__ import annotations

import argparse
from typing import Any

#: An option's default that marks it required.
REQUIRED = object()


def add_options(parser: argparse.ArgumentParser, *rows: tuple[Any, ...]) -> None:
    """Add options from rows ``(flag, default, help[, add_argument keywords])``.

    The type is the default's (``str`` for None unless the keywords give one), ``False`` makes a
    switch and :data:`REQUIRED` a required option; the help ends with the default, or with the
    keyword ``shown`` (e.g. ``"the task's"``) where the default alone would say too little ("none"
    for a None default).
    """
    for flag, default, text, *more in rows:
        kw = dict(*more)
        shown = kw.pop("shown", None)
        if default is REQUIRED:
            parser.add_argument(flag, required=True, help=f"{text} (required, no default)", **kw)
        elif default is False:
            parser.add_argument(flag, action="store_true", help=f"{text} (default: off)", **kw)
        else:
            kw.setdefault("type", type(default) if default is not None else str)
            end = shown if shown is not None else "none" if default is None else "%(default)s"
            parser.add_argument(flag, default=default, help=f"{text} (default: {end})", **kw)
