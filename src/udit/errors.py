"""The one error type udit raises for bad input; the CLI prints it as one line and exits 2."""


class UditError(Exception):
    """A user-facing error: the message names the file, key or flag and what was expected."""
