"""The one error type for bad input.

Everything r3m checks about what a user hands it (a config value, a file, a spec string, a
folder) raises :class:`InputError` or a subclass at the edge, before anything is written.
``r3m``'s ``main`` turns exactly these into one line on stderr and exit code 2; any other
exception is a bug and keeps its traceback. ``InputError`` subclasses ``ValueError`` so
library callers that catch ``ValueError`` keep working.
"""

from __future__ import annotations

__all__ = ["InputError", "Terminated", "first_line"]


class InputError(ValueError):
    """Bad input; the message names the file:line or field, the value and what is allowed."""


def first_line(err: BaseException) -> str:
    """The first line of a library's error message (its name when it has none): what an
    :class:`InputError` quotes of the error behind it."""
    return str(err).splitlines()[0] if str(err) else type(err).__name__


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill PID``, a scheduler's stop) during an ``r3m`` command: raised where
    the command is, like Ctrl-C's ``KeyboardInterrupt``, so that it stops the same clean
    way (workers terminated, queued runs cancelled, one line, exit 143)."""
