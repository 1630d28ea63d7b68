"""Exception types that the command line turns into one-line messages.

``UsageError`` maps to exit status 2 (the command was asked for something
invalid: an unknown key, a non-physical parameter, an existing output).
``DataError`` maps to exit status 1 (an input file is unreadable or invalid).
"""


class FclsError(Exception):
    """Base class of every error the tool reports without a traceback."""

    exit_code = 1


class UsageError(FclsError):
    """Invalid options, parameters or output paths (exit status 2)."""

    exit_code = 2


class DataError(FclsError):
    """An input file or its content is unusable (exit status 1)."""

    exit_code = 1


def describe(path, problem):
    """Return the one-line message ``PATH: PROBLEM``."""
    return f"{path}: {problem}"
