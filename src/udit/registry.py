"""The one place where component names map to classes.

A component registers itself with ``@register(kind, name)`` in a module that an entry point of the
``udit.components`` group names. udit's own components are registered exactly like a plugin's: its
``pyproject.toml`` lists its component modules in that group, so this module names no module of the
package, and :func:`discover` loads every entry point once, on the first lookup.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any, Literal, NamedTuple, TypeVar

from udit.errors import ArgumentError, UditError

KINDS = ("backbone", "block", "mask", "decoder", "obs_encoder", "objective", "scheduler")
ENTRY_POINT_GROUP = "udit.components"
_COMPONENTS: dict[str, dict[str, Callable[..., Any]]] = {kind: {} for kind in KINDS}
_discovered = False

T = TypeVar("T", bound=Callable[..., Any])


def register(kind: str, name: str) -> Callable[[T], T]:
    """Decorator: make ``obj`` buildable as ``build(kind, name, ...)``."""
    if kind not in _COMPONENTS:
        raise UditError(f"unknown component kind {kind!r}; kinds: {', '.join(KINDS)}")

    def decorator(obj: T) -> T:
        existing = _COMPONENTS[kind].get(name)
        if existing is not None and existing is not obj:
            raise UditError(f"{kind} {name!r} is registered twice ({existing.__module__} and {obj.__module__})")
        _COMPONENTS[kind][name] = obj
        return obj

    return decorator


def discover() -> None:
    """Import every module named in the ``udit.components`` entry-point group (built-ins and plugins), once."""
    global _discovered
    if _discovered:
        return
    _discovered = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        ep.load()
    if not _COMPONENTS["backbone"]:
        raise UditError("no udit components are registered: install udit (pip install -e .) so that its "
                        f"{ENTRY_POINT_GROUP} entry points exist")


def names(kind: str) -> list[str]:
    """Registered names of one kind, sorted."""
    discover()
    if kind not in _COMPONENTS:
        raise UditError(f"unknown component kind {kind!r}; kinds: {', '.join(KINDS)}")
    return sorted(_COMPONENTS[kind])


def get(kind: str, name: str) -> Callable[..., Any]:
    """The class (or factory) registered as ``name``."""
    available = names(kind)
    if name not in _COMPONENTS[kind]:
        raise UditError(f"unknown {kind} {name!r}; registered: {', '.join(available)}")
    return _COMPONENTS[kind][name]


def build(kind: str, name: str, **kwargs: Any) -> Any:
    """Instantiate the component registered as ``name``."""
    return get(kind, name)(**kwargs)


def parameters(kind: str, name: str) -> dict[str, inspect.Parameter]:
    """The constructor parameters of a registered component."""
    return dict(inspect.signature(get(kind, name)).parameters)


class Knob(NamedTuple):
    """A knob shared by components of one kind: its value, its default, and the argument that sets it."""

    value: Any
    default: Any
    argument: str


def check_with(kind: str, name: str, given: set[str], shared: dict[str, Knob], own: dict[str, Any],
               own_argument: str) -> None:
    """Refuse what ``name`` would not take: a shared knob set away from its default, or an unknown option.

    ``given`` names the contract arguments every component of the kind takes (a backbone's
    ``action_dim``, ``horizon``, ...). ``shared`` knobs are taken by only some components (a U-Net
    has no attention ``mask``): one that ``name`` does not take is refused when it is set away from
    its default, since the run would otherwise record an ablation that never happened, and left out
    when it is at its default. Every ``own`` option (the argument ``own_argument``) must be one
    ``name`` takes. The errors name the policy's arguments (:class:`udit.errors.ArgumentError`).
    """
    params = parameters(kind, name)
    for key, knob in shared.items():
        if key not in params and knob.value != knob.default:
            raise ArgumentError(f"`{knob.argument}`={knob.value!r} does not apply to {kind} {name!r}, which takes "
                                f"no {key}; leave it at its default {knob.default!r}")
    options = [p for p in params if p not in given and p not in shared]
    unknown = sorted(k for k in own if k not in options)
    if unknown:
        shared_argument = {k: f"`{shared[k].argument}`" for k in unknown if k in shared}
        hint = f" (set {', '.join(shared_argument.values())} instead)" if shared_argument else ""
        raise ArgumentError(f"`{own_argument}`: {kind} {name!r} takes no option(s) {', '.join(unknown)}{hint}; "
                            f"its own options: {', '.join(options) or 'none'}")


def build_with(kind: str, name: str, given: dict[str, Any], shared: dict[str, Knob], own: dict[str, Any]) -> Any:
    """Instantiate ``name`` from the contract arguments, the shared knobs it takes and its own options,
    which :func:`check_with` has refused or passed (the policy checks its arguments once, before it
    builds anything): what it is built with is exactly what the run records. A component refuses
    values it cannot take (a horizon its stages do not divide) with ValueError: that is reported as
    a one-line UditError naming the component."""
    params = parameters(kind, name)
    try:
        return get(kind, name)(**given, **{k: knob.value for k, knob in shared.items() if k in params}, **own)
    except ValueError as e:
        raise UditError(f"{kind} {name!r}: {e}") from None


def choice(kind: str) -> Any:
    """A ``Literal`` of the registered names, so the CLI lists them in ``--help`` and rejects others."""
    return Literal[tuple(names(kind))]
