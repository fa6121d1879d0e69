"""What ``isinstance`` against a ``runtime_checkable`` Protocol does not check: that each of the
protocol's methods is there with the protocol's parameters (names, kinds, defaults present; an
implementation may add keyword-only ones with a default) and
each class attribute with its annotated type (``isinstance`` only looks for the names)."""

from __future__ import annotations

import inspect
import typing


def _params(fn) -> list[tuple[str, object, bool]]:
    return [(p.name, p.kind, p.default is inspect.Parameter.empty)
            for p in inspect.signature(fn).parameters.values()]


def _compatible(want: list, got: list) -> bool:
    """``got`` has the parameters ``want``, then only keyword-only ones with a default (a call
    by the protocol's parameters still works)."""
    return got[:len(want)] == want and all(kind is inspect.Parameter.KEYWORD_ONLY and not required
                                           for _, kind, required in got[len(want):])


def protocol_mismatches(obj: object, proto: type) -> list[str]:
    """The members of ``proto`` that ``obj`` (an instance) lacks or has with other parameters."""
    cls = type(obj)
    out = []
    for name in sorted(typing._get_protocol_attrs(proto)):  # type: ignore[attr-defined]
        want = inspect.getattr_static(proto, name, None)
        got = inspect.getattr_static(cls, name, None)
        if want is None:  # an annotated attribute: ClassVar[int], ...
            kind = typing.get_args(typing.get_type_hints(proto)[name]) or (typing.get_type_hints(proto)[name],)
            if not isinstance(getattr(obj, name, None), kind[0]):
                out.append(f"{name}: not a {kind[0].__name__}")
        elif got is None:
            out.append(f"{name}: missing")
        elif type(want) is not type(got):
            out.append(f"{name}: a {type(got).__name__}, not a {type(want).__name__}")
        elif isinstance(want, property):
            continue
        elif not _compatible(_params(getattr(proto, name)), _params(getattr(cls, name))):
            out.append(f"{name}{inspect.signature(getattr(cls, name))} is not {name}"
                       f"{inspect.signature(getattr(proto, name))}")
    return out
