"""A strict YAML → frozen-dataclass loader (in the spirit of Drake's ``yaml_load_typed``).

Every value is checked against the dataclass field's type annotation; unknown
keys, missing required keys, wrong types and out-of-range numbers raise
:class:`~gateway.errors.ConfigError` naming the full key path.

Supported annotations: ``bool``, ``int``, ``float`` (an int is accepted),
``str``, ``pathlib.Path`` (resolved against the config file's folder and checked
to exist), ``Literal[...]``, ``X | None``, ``tuple[X, ...]``, fixed
``tuple[X, Y]``, ``dict[str, X]``, nested dataclasses, and *tagged unions* of
dataclasses that each declare ``kind: Literal["name"]`` as a field.
Range limits come from field metadata built by :func:`num`.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

from proprio.core.errors import ConfigError

T = TypeVar("T")

_MISSING = dataclasses.MISSING


def num(
    default: Any = _MISSING,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field with numeric range limits (inclusive ``ge``/``le``, exclusive ``gt``/``lt``)."""
    meta = {"ge": ge, "gt": gt, "le": le, "lt": lt, "doc": doc}
    if default is _MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict)):
        raise TypeError("use a tuple default")
    return dataclasses.field(default=default, metadata=meta)


def _type_name(tp: Any) -> str:
    if tp is type(None):
        return "null"
    if isinstance(tp, type):
        return {"str": "a string", "int": "an integer", "float": "a number", "bool": "true or false"}.get(tp.__name__, tp.__name__)
    return str(tp).replace("typing.", "")


def _kind_of(cls: type) -> tuple[str, ...]:
    hints = typing.get_type_hints(cls)
    tp = hints.get("kind")
    if tp is None or get_origin(tp) is not Literal:
        return ()
    return tuple(get_args(tp))


class Loader:
    """Converts plain YAML data into typed frozen dataclasses.

    :param base_dir: folder against which relative ``Path`` values are resolved.
    """

    def __init__(self, base_dir: Path) -> None:
        self.base_dir = base_dir

    def load(self, cls: type[T], data: Any, key: str = "") -> T:
        return self._convert(cls, data, key)

    # -- dispatch ---------------------------------------------------------
    def _convert(self, tp: Any, value: Any, key: str, meta: typing.Mapping[str, Any] | None = None) -> Any:
        origin = get_origin(tp)
        if dataclasses.is_dataclass(tp):
            return self._dataclass(tp, value, key)
        if origin in (typing.Union, types.UnionType):
            return self._union(tp, value, key, meta)
        if origin is Literal:
            allowed = get_args(tp)
            if value not in allowed or isinstance(value, bool) != any(isinstance(a, bool) for a in allowed):
                raise ConfigError(key, f"expected one of {list(allowed)}, got {value!r}")
            return value
        if origin is tuple:
            return self._tuple(tp, value, key, meta)
        if origin is dict:
            return self._dict(tp, value, key)
        if tp is Path:
            return self._path(value, key)
        if tp is bool:
            if not isinstance(value, bool):
                raise ConfigError(key, f"expected true or false, got {value!r}")
            return value
        if tp is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(key, f"expected an integer, got {value!r}")
            self._check_range(value, key, meta)  # compared as an int: a huge one has no float
            return value
        if tp is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(key, f"expected a number, got {value!r}")
            try:
                f = float(value)
            except OverflowError:
                raise ConfigError(key, "expected a finite number, got an integer beyond the float range") from None
            if f != f or f in (float("inf"), float("-inf")):
                raise ConfigError(key, f"expected a finite number, got {value!r}")
            self._check_range(f, key, meta)
            return f
        if tp is str:
            if not isinstance(value, str) or not value:
                raise ConfigError(key, f"expected a non-empty string, got {value!r}")
            return value
        raise TypeError(f"unsupported annotation {tp!r} at {key}")  # programming error, not user error

    # -- pieces -----------------------------------------------------------
    @staticmethod
    def _check_range(x: float, key: str, meta: typing.Mapping[str, Any] | None) -> None:
        if not meta:
            return
        ge, gt, le, lt = meta.get("ge"), meta.get("gt"), meta.get("le"), meta.get("lt")
        shown = f"{x:g}" if isinstance(x, float) or abs(x) < 10**300 else "an integer beyond the float range"
        if ge is not None and x < ge:
            raise ConfigError(key, f"must be >= {ge}, got {shown}")
        if gt is not None and x <= gt:
            raise ConfigError(key, f"must be > {gt}, got {shown}")
        if le is not None and x > le:
            raise ConfigError(key, f"must be <= {le}, got {shown}")
        if lt is not None and x >= lt:
            raise ConfigError(key, f"must be < {lt}, got {shown}")

    def _dataclass(self, cls: Any, value: Any, key: str) -> Any:
        if not isinstance(value, dict):
            raise ConfigError(key, f"expected a mapping of {cls.__name__} keys, got {value!r}")
        hints = typing.get_type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls) if f.init and not f.metadata.get("internal")}
        for k in value:
            if k not in fields:
                known = ", ".join(sorted(fields))
                raise ConfigError(_join(key, str(k) or repr(k)), f"unknown key (known keys here: {known})")
        kwargs: dict[str, Any] = {}
        for name, f in fields.items():
            sub = _join(key, name)
            if name in value:
                kwargs[name] = self._convert(hints[name], value[name], sub, f.metadata)
            elif f.default is _MISSING and f.default_factory is _MISSING:
                raise ConfigError(sub, "required key is missing")
        try:
            return cls(**kwargs)
        except ConfigError as e:
            if e.key and key and not e.key.startswith(key):
                raise ConfigError(_join(key, e.key), e.message) from None
            raise

    def _union(self, tp: Any, value: Any, key: str, meta: typing.Mapping[str, Any] | None) -> Any:
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            if type(None) in get_args(tp):
                return None
            raise ConfigError(key, "must not be null")
        if len(args) == 1:
            return self._convert(args[0], value, key, meta)
        if all(dataclasses.is_dataclass(a) for a in args):  # tagged union on 'kind'
            kinds = {k: a for a in args for k in _kind_of(a)}
            if not isinstance(value, dict) or "kind" not in value:
                raise ConfigError(_join(key, "kind"), f"required key is missing (one of {sorted(kinds)})")
            kind = value["kind"]
            cls = kinds.get(kind) if isinstance(kind, str) else None  # a list or mapping is not hashable
            if cls is None:
                raise ConfigError(_join(key, "kind"), f"unknown kind {value['kind']!r}; expected one of {sorted(kinds)}")
            return self._dataclass(cls, value, key)
        errors = []
        for a in args:
            try:
                return self._convert(a, value, key, meta)
            except ConfigError as e:
                errors.append(e.message)
        raise ConfigError(key, " or ".join(errors))

    def _tuple(self, tp: Any, value: Any, key: str, meta: typing.Mapping[str, Any] | None) -> tuple[Any, ...]:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(self._convert(args[0], v, f"{key}[{i}]", meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(key, f"expected a list of {len(args)} values, got {len(value)}")
        return tuple(self._convert(a, v, f"{key}[{i}]", meta) for i, (a, v) in enumerate(zip(args, value)))

    def _dict(self, tp: Any, value: Any, key: str) -> dict[str, Any]:
        _, vt = get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(key, f"expected a mapping, got {value!r}")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ConfigError(key, f"keys must be strings, got {k!r}")
            out[k] = self._convert(vt, v, _join(key, k))
        return out

    def _path(self, value: Any, key: str) -> Path:
        if not isinstance(value, str) or not value:
            raise ConfigError(key, f"expected a file path, got {value!r}")
        try:
            p = Path(value).expanduser()
            if not p.is_absolute():
                p = (self.base_dir / p).resolve()
            found = p.is_file()
        except (OSError, ValueError, RuntimeError) as e:  # name too long, NUL byte, unknown ~user
            raise ConfigError(key, f"not a usable file path {value!r}: {e}") from None
        if not found:
            raise ConfigError(key, f"file not found: {p}")
        return p


def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def to_plain(obj: Any) -> Any:
    """The effective configuration as plain data (for the config queryable and recordings)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj


def documented(default: Any = _MISSING, doc: str = "") -> Any:
    """A dataclass field without range limits, carrying its one-line meaning for the config reference."""
    return num(default, doc=doc)
