"""The project's error base: every expected, user-facing problem is a UChainError.

It subclasses ValueError so that API users can catch ValueError as documented;
the CLI turns it into one line on stderr and exit code 2.
"""


class UChainError(ValueError):
    """A problem with the user's input (a file, a name, a parameter)."""


class ScenarioError(UChainError):
    """A scenario file or dict that cannot be used; the message names the field."""


class UnsafeLoadWarning(UserWarning):
    """A file was unpickled on the user's explicit request (a trust flag)."""
