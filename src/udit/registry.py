"""The one place where component names map to classes.

A component registers itself with ``@register(kind, name)``. Every module under ``udit.nn`` is
imported by :func:`discover`, as is every entry point in the ``udit.components`` group, so a new
file in ``udit/nn/`` (or an installed plugin package) is usable from the CLI with no other edit.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any, Literal, TypeVar

from udit.errors import UditError

KINDS = ("backbone", "block", "mask", "decoder", "obs_encoder", "scheduler")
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
    """Import the built-in component modules and installed plugins once."""
    global _discovered
    if _discovered:
        return
    _discovered = True
    import udit.nn

    for module in pkgutil.iter_modules(udit.nn.__path__, "udit.nn."):
        importlib.import_module(module.name)
    importlib.import_module("udit.diffusion")
    for ep in entry_points(group="udit.components"):
        ep.load()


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


def build_with(kind: str, name: str, shared: dict[str, Any], **own: Any) -> Any:
    """Instantiate ``name`` with the ``shared`` arguments its signature accepts, plus its ``own``.

    Components of one kind share a few knobs (every backbone gets ``action_dim``, ``width``, ...), but
    not all of them: a U-Net has no attention ``mask``. Unknown ``own`` arguments still raise.
    """
    cls = get(kind, name)
    params = inspect.signature(cls).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return cls(**{**shared, **own})
    unknown = sorted(set(own) - set(params))
    if unknown:
        raise UditError(f"{kind} {name!r} takes no argument(s) {', '.join(unknown)}; "
                        f"its own arguments: {', '.join(p for p in params if p not in shared)}")
    return cls(**{**{k: v for k, v in shared.items() if k in params}, **own})


def choice(kind: str) -> Any:
    """A ``Literal`` of the registered names, so the CLI lists them in ``--help`` and rejects others."""
    return Literal[tuple(names(kind))]
