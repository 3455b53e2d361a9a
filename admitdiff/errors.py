"""The one exception type for a user's mistake.

A :class:`UserError` is raised where input from the user (a command-line value, a YAML field, a data or
export folder) is wrong: its message is ONE line that names what was wrong and what would be right. The
``admitdiff`` command prints it as ``admitdiff <command>: error: <message>`` and exits with status 2, with no
traceback (``--debug`` shows one). Anything else that escapes is a bug and keeps its traceback.

It subclasses :class:`ValueError` so that code validating values can raise it where a ``ValueError`` was
raised before, and callers catching ``ValueError`` keep working.
"""

from __future__ import annotations


class UserError(ValueError):
    """A user's mistake: bad argument, bad config field, missing or mismatched file. One-line message."""


EXIT_USER_ERROR = 2   # the exit status of a user's mistake (argparse uses the same)


def one_line(err: BaseException | str) -> str:
    """A message on one line: its non-empty lines, stripped, joined with "; " (the exception's type if empty)."""
    text = "; ".join(line.strip() for line in str(err).splitlines() if line.strip())
    return text or type(err).__name__
