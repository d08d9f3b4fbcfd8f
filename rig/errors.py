"""User-facing errors: raised for bad input, printed without a traceback by the CLIs."""

from __future__ import annotations


class RigError(Exception):
    """A user's mistake or an unusable environment; the message says what and what to do."""

    exit_code = 2
