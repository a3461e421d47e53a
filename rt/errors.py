"""The one error type for bad input, and how the CLI reports it.

Every check of a file the user hands us (platform, plant, controller, run config,
DBC) raises :class:`InputError` naming the file and the field. The CLI prints
``str(error)`` as one line on stderr and exits with status 2, before anything
is activated, commanded or written.
"""

from __future__ import annotations

from os import PathLike

EXIT_BAD_INPUT = 2


class InputError(Exception):
    """Bad input: ``FILE: FIELD: what is wrong`` on one line."""

    def __init__(self, source: str | PathLike[str] | None, field: str | None, message: str):
        self.source = None if source is None else str(source)
        # a field built from a user's key (e.g. "unknown key") stays on one line
        self.field = field if field is None or field.isprintable() else repr(field)
        self.message = " ".join(str(message).split())  # always one line
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [p for p in (self.source, self.field) if p]
        return ": ".join([*parts, self.message])
