"""The one error type udit raises for bad input; the CLI prints it as one line and exits 2."""

from __future__ import annotations

import argparse
import difflib
import re


class UditError(Exception):
    """A user-facing error: the message names the file, key or flag and what was expected."""


class NonFiniteAction(UditError):
    """A policy computed a NaN or inf action: it is stopped before it reaches an environment or a robot
    (:func:`udit.actions.to_env`); the episode loop adds where it happened."""


class ObservationOutOfRange(UditError):
    """An observation far outside what the policy was trained on, from which it computes no action
    (:meth:`udit.Policy.check_observations`). A robot loop stops on it; a simulated episode ends there,
    failed (the policy drove the scene where it was never shown, as an early policy knocking the cube
    off the table does), and the evaluation or the training it rolls out for goes on. ``rows``: the
    message of each refused row of a batch."""

    def __init__(self, rows: dict[int, str]) -> None:
        super().__init__(next(iter(rows.values())))
        self.rows = rows

    def __reduce__(self) -> tuple:  # raised in a worker process, rebuilt in the parent with its rows
        return type(self), (self.rows,)


class DeadlineExceeded(UditError):
    """No reply from ``udit serve`` within the deadline a robot loop gave ``PolicyClient.act``: the loop
    holds the robot or stops it, then resets the client (a late reply is never taken for a later request's)."""


class ArgumentError(UditError):
    """A bad value of a policy's (model) argument. The library names each argument it speaks of in
    backticks, as Python spells it (`` `lr`=0.0: must be a number > 0 ``); the command line, where
    the value came from a ``--model.<name>`` flag or a config's ``model:`` section, respells them
    once, in :meth:`as_flags`."""

    def as_flags(self) -> UditError:
        return UditError(re.sub(r"`([\w.]+)`", r"--model.\1", str(self)))


def flags_given(argv: list[str], flags: tuple[str, ...]) -> list[str]:
    """Those of ``flags`` that ``argv`` gives itself (``--f v`` or ``--f=v``), in ``flags``' order: a
    value a default or a base config set is not among them."""
    return [f for f in flags if any(a == f or a.startswith(f"{f}=") for a in argv)]


def flag_suggestion(parser: argparse.ArgumentParser, message: str) -> str:
    """"; did you mean --x?" when argparse's ``message`` refuses a flag close to one of ``parser``'s, else ""
    (only a hint: the flag stays refused, as abbreviations are)."""
    unknown = re.search(r"nrecognized arguments: (--[\w.]+)", message)
    if unknown is None:
        return ""
    # argparse keeps its flags only in this private index; this is the one place udit reads it.
    flags = list(getattr(parser, "_option_string_actions", {}))
    close = difflib.get_close_matches(unknown.group(1), flags, n=1, cutoff=0.75)
    return f"; did you mean {close[0]}?" if close else ""
