"""The optimizer registry: names to optimizers, built-in, from entry points or added at runtime.

``@register("name", **defaults)`` on an :class:`~handsearch.optimizers.Optimizer`
subclass adds it under a name; stacking several decorators with different defaults
registers configured variants of one class, as Nevergrad's ``ConfiguredOptimizer``
does ("a partial with a name"). :func:`make` builds one by name, :func:`available`
lists the names, :func:`describe` says what each is and where it comes from.

Built-ins register themselves when ``handsearch.optimizers`` is imported. Third-party
packages add optimizers through the entry-point group ``handsearch.optimizers``::

    [project.entry-points."handsearch.optimizers"]
    sa = "handsearch_sa:SimulatedAnnealing"

Entry points are loaded lazily, on the first :func:`available`, :func:`make` or
:func:`describe`; one that fails to load (any exception at import, ``SystemExit``
included; only ``KeyboardInterrupt`` passes) gives a warning naming the entry point,
its distribution and the exception, is skipped and is listed by :func:`broken`, so a
broken plugin never breaks the library. :func:`refresh` forgets them
and looks again (after installing a plugin into a running process, or in tests).

Names with a colon are *families*: ``nevergrad:<Name>`` builds any Nevergrad
optimizer by its own name (see :mod:`handsearch.optimizers.nevergrad_bridge`).
"""

from __future__ import annotations

import difflib
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any, TypeVar

from handsearch.optimizers.protocol import Optimizer

__all__ = [
    "ENTRY_POINT_GROUP",
    "OptimizerInfo",
    "available",
    "broken",
    "describe",
    "make",
    "refresh",
    "register",
    "register_family",
    "unregister",
]

ENTRY_POINT_GROUP = "handsearch.optimizers"
BUILT_IN = "built-in"

T = TypeVar("T", bound=type[Optimizer])


@dataclass(frozen=True)
class OptimizerInfo:
    """One registered name: the class, its configured defaults and where it came from.

    ``origin`` is ``"built-in"``, ``"entry point (<distribution>)"`` or
    ``"registered at runtime (<module>)"``.
    """

    name: str
    cls: type[Optimizer] | None
    description: str
    origin: str
    defaults: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class _Family:
    prefix: str
    build: Callable[..., Optimizer]
    description: Callable[[], str]
    origin: str


_entries: dict[str, OptimizerInfo] = {}
_broken: dict[str, str] = {}  # entry points that failed to load: name -> why
_families: dict[str, _Family] = {}
_discovered = False
_loading: str | None = None  # origin of registrations made while an entry point loads


def _first_line(text: str | None) -> str:
    for line in (text or "").strip().splitlines():
        if line.strip():
            return line.strip()
    return ""


def _origin_of(cls: type) -> str:
    if _loading is not None:
        return _loading
    if cls.__module__.startswith("handsearch.optimizers."):
        return BUILT_IN
    return f"registered at runtime ({cls.__module__})"


def _check_defaults(name: str, cls: type[Optimizer], options: Mapping[str, Any]) -> None:
    accepted = cls.option_names()
    unknown = [k for k in options if k not in accepted]
    if unknown:
        raise ValueError(
            f"optimizer {name!r} has no option {unknown[0]!r}; its options are: "
            f"{', '.join(accepted) or '(none)'}"
        )


def register(name: str, *, description: str | None = None, **defaults: Any) -> Callable[[T], T]:
    """Class decorator: register ``cls`` under ``name`` with option ``defaults``.

    ``description`` (one line) defaults to the first line of the class docstring.
    Registering a name twice raises, unless it is the same class again (a module run
    twice in a notebook); entry points cannot shadow an existing name.
    """
    if not isinstance(name, str) or not name or ":" in name or name != name.strip():
        raise ValueError(
            f"optimizer name must be a non-empty string without ':' or surrounding spaces, "
            f"got {name!r} (names with ':' are families, see register_family)"
        )

    def decorator(cls: T) -> T:
        if not (isinstance(cls, type) and issubclass(cls, Optimizer)):
            raise TypeError(f"register({name!r}) decorates Optimizer subclasses, got {cls!r}")
        _check_defaults(name, cls, defaults)
        old = _entries.get(name)
        if old is not None and not _same_class(old.cls, cls):
            raise ValueError(
                f"optimizer name {name!r} is already registered ({old.origin}: "
                f"{old.cls.__module__}.{old.cls.__qualname__}); call unregister({name!r}) first"
            )
        _entries[name] = OptimizerInfo(
            name=name,
            cls=cls,
            description=description or _first_line(cls.__doc__) or cls.__qualname__,
            origin=_origin_of(cls) if old is None else old.origin,
            defaults=dict(defaults),
        )
        return cls

    return decorator


def _same_class(a: type | None, b: type) -> bool:
    return a is b or (
        a is not None and (a.__module__, a.__qualname__) == (b.__module__, b.__qualname__)
    )


def register_family(
    prefix: str, build: Callable[..., Optimizer], *, description: Callable[[], str]
) -> None:
    """Register a family: ``make("prefix:Foo", **options)`` calls ``build("Foo", **options)``."""
    _families[prefix] = _Family(prefix, build, description, BUILT_IN)


def unregister(name: str) -> None:
    """Remove a name registered at runtime (no error if absent)."""
    _entries.pop(name, None)


def refresh() -> None:
    """Forget what entry points registered; they are looked up again on next use."""
    global _discovered
    for name in [n for n, e in _entries.items() if e.origin.startswith("entry point")]:
        del _entries[name]
    _broken.clear()
    _discovered = False


def _discover() -> None:
    """Load the entry points of group ``handsearch.optimizers`` once."""
    global _discovered, _loading
    if _discovered:
        return
    _discovered = True
    seen: set[tuple[str, str]] = set()
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if (ep.name, ep.value) in seen:  # the same distribution found twice on sys.path
            continue
        seen.add((ep.name, ep.value))
        dist = ep.dist.name if ep.dist is not None else "unknown distribution"
        origin = f"entry point ({dist})"
        old = _entries.get(ep.name)
        if old is not None and not old.origin.startswith("registered at runtime"):
            warnings.warn(
                f"handsearch.optimizers: entry point {ep.name!r} of distribution {dist!r} "
                f"ignored: the name is already registered ({old.origin})",
                RuntimeWarning,
                stacklevel=3,
            )
            continue
        _loading = origin
        try:
            obj = ep.load()
            if not (isinstance(obj, type) and issubclass(obj, Optimizer)):
                raise TypeError(f"{ep.value} is {obj!r}, not an Optimizer subclass")
            old = _entries.get(ep.name)
            if old is not None and not _same_class(old.cls, obj):
                raise ValueError(f"the name is already registered ({old.origin})")
            _entries.pop(ep.name, None)
            register(ep.name, **(old.defaults if old else {}))(obj)
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # SystemExit at import too: skip the plugin, name it
            reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            _broken[ep.name] = f"{ep.value} of distribution {dist!r}: {reason}"
            warnings.warn(
                f"handsearch.optimizers: entry point {ep.name!r} = {ep.value!r} of distribution "
                f"{dist!r} failed to load and is skipped: {reason}",
                RuntimeWarning,
                stacklevel=3,
            )
        finally:
            _loading = None


def broken() -> dict[str, str]:
    """Entry points that failed to load and were skipped: name -> what and why (one line)."""
    _discover()
    return dict(_broken)


def available() -> list[str]:
    """Sorted names that :func:`make` accepts (families are listed by :func:`describe`)."""
    _discover()
    return sorted(_entries)


def describe() -> list[OptimizerInfo]:
    """Every registered optimizer, then every family (as ``prefix:<Name>``), sorted by name."""
    _discover()
    infos = sorted(_entries.values(), key=lambda e: e.name)
    for fam in sorted(_families.values(), key=lambda f: f.prefix):
        infos.append(OptimizerInfo(f"{fam.prefix}:<Name>", None, fam.description(), fam.origin))
    return infos


def _known() -> str:
    return ", ".join(available() + [f"{p}:<Name>" for p in sorted(_families)])


def make(name: str, **options: Any) -> Optimizer:
    """A new optimizer by registered name; ``options`` override the registered defaults."""
    if not isinstance(name, str):
        raise TypeError(f"optimizer name must be a string, got {type(name).__name__}")
    prefix, colon, rest = name.partition(":")
    if colon:
        family = _families.get(prefix)
        if family is None or not rest:
            raise ValueError(f"unknown optimizer {name!r}; known: {_known()}")
        opt = family.build(rest, **options)
        opt.name = name
        return opt
    _discover()
    info = _entries.get(name)
    if info is None:
        close = difflib.get_close_matches(name, list(_entries), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown optimizer {name!r}{hint}; known: {_known()}")
    _check_defaults(name, info.cls, options)
    opt = info.cls(**{**info.defaults, **options})
    opt.name = name
    return opt
