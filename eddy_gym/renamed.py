"""Old spellings of renamed public names, kept for one version with a :class:`DeprecationWarning`.

Three kinds of rename are served, each warning with the new name:

* :func:`renamed_fields`: a class's constructor keywords and attributes (dataclasses included):
  ``ActuatorParams(slew_rate=500.0)`` builds ``ActuatorParams(slew=500.0)``, and
  ``params.slew_rate`` reads ``params.slew``;
* :class:`RenamedAttribute`: an attribute alone (the constructor keyword kept its name);
* :func:`renamed_keywords`: a function's keyword arguments;
* :func:`renamed_constants`: a module's constants, through the module's ``__getattr__``.

:data:`RENAMED` lists every rename so that the docs and the tests can walk it.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

__all__ = ["RENAMED", "RenamedAttribute", "renamed_fields", "renamed_keywords", "renamed_constants"]

T = TypeVar("T")

RENAMED: dict[str, dict[str, str]] = {}
"""``"module.Owner"`` (or ``"module"`` for constants) -> {old name: new name}, filled by the decorators."""


def _warn(owner: str, old: str, new: str, stacklevel: int) -> None:
    warnings.warn(
        f"{owner}: {old!r} is deprecated and will be removed in the next version; use {new!r}",
        DeprecationWarning,
        stacklevel=stacklevel + 1,
    )


def _map_keywords(owner: str, renames: Mapping[str, str], kwargs: dict[str, Any]) -> None:
    for old, new in renames.items():
        if old in kwargs:
            if new in kwargs:
                raise TypeError(f"{owner}: give {new!r} only, not also its old name {old!r}")
            _warn(owner, old, new, 3)
            kwargs[new] = kwargs.pop(old)


class RenamedAttribute:
    """A class attribute under its old name that warns and reads (or writes) the new one:
    ``force_scale = RenamedAttribute("newtons_per_action")`` in a class body."""

    def __init__(self, new: str) -> None:
        self.new = new
        self.old = ""
        self.owner = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.old, self.owner = name, f"{owner.__module__}.{owner.__qualname__}"
        RENAMED.setdefault(self.owner, {})[name] = self.new

    def __get__(self, obj: Any, objtype: type | None = None) -> Any:
        if obj is None:  # on the class: the new name's class attribute (a dataclass default), if any
            if objtype is None or not hasattr(objtype, self.new):
                return self
            _warn(self.owner, self.old, self.new, 2)
            return getattr(objtype, self.new)
        _warn(self.owner, self.old, self.new, 2)
        return getattr(obj, self.new)

    def __set__(self, obj: Any, value: Any) -> None:
        _warn(self.owner, self.old, self.new, 2)
        setattr(obj, self.new, value)


def renamed_fields(**renames: str) -> Callable[[type[T]], type[T]]:
    """Class decorator: accept each old keyword in the constructor and read each old attribute,
    warning; an object pickled under the old names unpickles under the new ones.  ``renames``
    maps old name -> new name.  (``dataclasses.replace`` takes the new names only.)"""

    def decorate(cls: type[T]) -> type[T]:
        owner = f"{cls.__module__}.{cls.__qualname__}"
        RENAMED.setdefault(owner, {}).update(renames)
        init = cls.__init__

        @functools.wraps(init)
        def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
            _map_keywords(owner, renames, kwargs)
            init(self, *args, **kwargs)

        setattr(cls, "__init__", __init__)  # noqa: B010 (mypy refuses assigning a method)
        if "__setstate__" not in cls.__dict__ and not hasattr(cls, "__slots__"):

            def __setstate__(self: Any, state: dict[str, Any]) -> None:
                self.__dict__.update({renames.get(k, k): v for k, v in state.items()})

            setattr(cls, "__setstate__", __setstate__)  # noqa: B010
        for old, new in renames.items():
            attribute = RenamedAttribute(new)
            attribute.__set_name__(cls, old)
            setattr(cls, old, attribute)
        return cls

    return decorate


def renamed_keywords(**renames: str) -> Callable[[Callable[..., T]], Callable[..., T]]:
    """Function decorator: accept each old keyword argument, warning."""

    def decorate(func: Callable[..., T]) -> Callable[..., T]:
        owner = f"{func.__module__}.{func.__qualname__}"
        RENAMED[owner] = dict(renames)

        @functools.wraps(func)
        def wrapper(*args: Any, **kwargs: Any) -> T:
            _map_keywords(owner, renames, kwargs)
            return func(*args, **kwargs)

        return wrapper

    return decorate


def renamed_constants(module: str, namespace: Mapping[str, Any], **renames: str) -> Callable[[str], Any]:
    """A module ``__getattr__`` serving each old constant name (warning) from ``namespace``
    (the module's ``globals()``); other unknown names raise :class:`AttributeError` as usual."""
    RENAMED[module] = dict(renames)

    def __getattr__(name: str) -> Any:
        if name in renames:
            _warn(module, name, renames[name], 2)
            return namespace[renames[name]]
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
