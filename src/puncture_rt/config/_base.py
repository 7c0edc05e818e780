"""Shared pydantic base and the TOML loader that turns every failure into one ConfigError.

Every model derived from :class:`Model` is strict about numbers: a non-finite float
(``nan``, ``inf``) is refused everywhere, and so is a boolean or a string where a number
belongs (``k1 = true`` is an error, not ``k1 = 1.0``).
"""

from __future__ import annotations

import copy
import re
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from puncture_rt.core.errors import ConfigError

M = TypeVar("M", bound=BaseModel)

#: longest path or name string accepted in a config file, characters
PATH_MAX_CHARS = 4096


class LocatedValueError(ValueError):
    """A cross-field rule broken at a nested location (e.g. ``scenario.phases[1].impedance``).

    Raised by model validators; :func:`config_error_from_validation` reports ``field``
    (relative to the model that raised) instead of the model's own location.
    """

    def __init__(self, field: str, rule: str) -> None:
        self.field = field
        self.rule = rule
        super().__init__(rule)


def _is_number_type(tp: Any) -> bool:
    """Whether an annotation is a number (int/float), optionally in a union, list or tuple."""
    if tp is bool:
        return False
    if tp in (int, float):
        return True
    origin = typing.get_origin(tp)
    if origin is typing.Literal:  # schema_version: Literal[1] would take True == 1
        values = typing.get_args(tp)
        return bool(values) and all(isinstance(a, int | float) and not isinstance(a, bool) for a in values)
    if origin is typing.Annotated:
        return _is_number_type(typing.get_args(tp)[0])
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        return bool(members) and all(_is_number_type(a) for a in members)
    if origin in (list, tuple):
        items = [a for a in typing.get_args(tp) if a is not Ellipsis]
        return bool(items) and all(_is_number_type(a) for a in items)
    return False


def _not_a_number(value: Any) -> str | None:
    """Why ``value`` is not acceptable as a number (None: it is an int or a float)."""
    if isinstance(value, bool):
        return "Input should be a valid number, not a boolean"
    if isinstance(value, str):
        return "Input should be a valid number, not a string"
    return None


class Model(BaseModel):
    """Frozen model that rejects unknown keys, non-finite floats and booleans for numbers."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _strict_numbers(cls, data: Any) -> Any:
        # pydantic's lax mode would take True as 1.0 and "30" as 30.0: refuse both
        if not isinstance(data, dict):
            return data
        for key, value in data.items():
            field = cls.model_fields.get(key) if isinstance(key, str) else None
            if field is None or not _is_number_type(field.annotation):
                continue
            items = value if isinstance(value, list | tuple) else [value]
            for i, item in enumerate(items):
                why = _not_a_number(item)
                if why is not None:
                    where = f"{key}[{i}]" if isinstance(value, list | tuple) else key
                    raise LocatedValueError(where, f"{why} (got {item!r})")
        return data


def safe_path_string(value: str, *, what: str) -> str:
    """Refuse a path string that no file system takes (NUL byte, absurd length)."""
    if "\x00" in value:
        raise ValueError(f"{what} must not contain a NUL character")
    if len(value) > PATH_MAX_CHARS:
        raise ValueError(f"{what} is longer than {PATH_MAX_CHARS} characters")
    return value


_SAFE_NAME = re.compile(r"[A-Za-z0-9_\-][A-Za-z0-9_.\-]{0,63}")


def safe_name(value: str, *, what: str) -> str:
    """Refuse a name that is not safe as one file-name component (no ``/``, no ``..``)."""
    if _SAFE_NAME.fullmatch(value) is None:
        raise ValueError(f"{what} must be 1–64 letters, digits, '_', '-' or '.', not starting with '.' "
                         f"(it becomes part of a file name)")
    return value


def _loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def config_error_from_validation(exc: ValidationError, *, source: str | Path) -> ConfigError:
    """Build a one-line ConfigError from the first pydantic error (others are counted)."""
    errors = exc.errors(include_url=False)
    first = errors[0]
    msg = str(first["msg"])
    # pydantic prefixes our own ValueErrors with "Value error, "
    msg = msg.removeprefix("Value error, ")
    field = _loc(tuple(first["loc"]))
    located = (first.get("ctx") or {}).get("error")
    if isinstance(located, LocatedValueError):
        field = ".".join(p for p in (field, located.field) if p).replace(".[", "[")
        msg = located.rule
    elif first["type"] == "extra_forbidden":
        msg = "unknown key (not part of the schema)"
    elif first["type"] == "missing":
        msg = "required field is missing"
    if "input" in first and first["type"] not in ("missing", "extra_forbidden") and not isinstance(located, LocatedValueError):
        inp = first["input"]
        if not isinstance(inp, dict | list):
            text = repr(inp)
            msg = f"{msg} (got {text[:80] + '…' if len(text) > 80 else text})"
    more = len(errors) - 1
    if more:
        msg += f" (and {more} more error{'s' if more > 1 else ''})"
    return ConfigError(source=source, field=field, rule=msg.replace("\n", " "))


def _parse_toml(text: str) -> dict[str, Any]:
    """tomllib.loads that also reports absurd nesting as a TOMLDecodeError."""
    try:
        return tomllib.loads(text)
    except RecursionError:
        raise tomllib.TOMLDecodeError("arrays or tables nested too deeply") from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, raising ConfigError (never a traceback) on any failure."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            raw = fh.read()
        return _parse_toml(raw.decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(source=p, field="", rule="file not found") from None
    except IsADirectoryError:
        raise ConfigError(source=p, field="", rule="is a directory, expected a TOML file") from None
    except PermissionError:
        raise ConfigError(source=p, field="", rule="permission denied") from None
    except UnicodeDecodeError:
        raise ConfigError(source=p, field="", rule="not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source=p, field="", rule=f"invalid TOML: {exc}") from None
    except (OSError, ValueError) as exc:  # ENAMETOOLONG, ELOOP, a NUL in the path, ...
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ConfigError(source=p, field="", rule=f"cannot read: {reason}") from None


def validate(model: type[M], data: dict[str, Any], *, source: str | Path) -> M:
    """Validate ``data`` against ``model``; errors become a ConfigError naming ``source``."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise config_error_from_validation(exc, source=source) from None
    except RecursionError:
        raise ConfigError(source=source, field="", rule="values nested too deeply") from None
    except (OverflowError, ZeroDivisionError) as exc:  # a rule's arithmetic on extreme (finite) values
        raise ConfigError(source=source, field="", rule=f"values too extreme to check ({exc})") from None


_KEY_PART = re.compile(r"^([A-Za-z0-9_\-]+)((?:\[\d+\])*)$")


def _split_key(key: str, *, source: str) -> list[str | int]:
    """``scenario.phases[1].duration_s`` → ``["scenario", "phases", 1, "duration_s"]``."""
    parts: list[str | int] = []
    for chunk in key.split("."):
        m = _KEY_PART.match(chunk)
        if m is None:
            raise ConfigError(source=source, field=key, rule="override key must look like a.b[0].c")
        parts.append(m.group(1))
        parts.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return parts


def apply_overrides(data: dict[str, Any], overrides: list[str], *, source: str,
                    defaults: dict[str, Any] | None = None) -> dict[str, Any]:
    """Apply ``key.path=value`` overrides (value parsed as a TOML value) to a raw dict.

    ``--set impedance.k_f=1``, ``--set 'controller="tdic"'`` and
    ``--set 'scenario.phases[0].duration_s=2'`` all work; a value that is not valid TOML
    is taken as a plain string. A table the file leaves out is filled from ``defaults``
    (the model's defaults, as a dict) before one of its keys is overridden, so that
    ``--set scenario.name=x`` keeps the default phases.
    """
    for item in overrides:
        if "=" not in item:
            raise ConfigError(source=source, field=item, rule="override must look like key.path=value")
        key, raw = item.split("=", 1)
        key = key.strip()
        try:
            value = _parse_toml(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError as exc:
            if "nested too deeply" in str(exc):
                raise ConfigError(source=source, field=key, rule="value nested too deeply") from None
            value = raw
        parts = _split_key(key, source=source)
        node: Any = data
        dflt: Any = defaults
        for i, part in enumerate(parts[:-1]):
            dflt = _child(dflt, part)
            if isinstance(part, int):
                if not isinstance(node, list) or part >= len(node):
                    raise ConfigError(source=source, field=key, rule=f"index [{part}] is out of range")
                node = node[part]
            else:
                if not isinstance(node, dict):
                    raise ConfigError(source=source, field=key, rule=f"{parts[i - 1]!r} is not a table")
                if part not in node:
                    nxt = parts[i + 1]
                    node[part] = copy.deepcopy(dflt) if isinstance(dflt, dict | list) else ([] if isinstance(nxt, int) else {})
                node = node[part]
            if not isinstance(node, dict | list):
                raise ConfigError(source=source, field=key, rule=f"{part!r} is not a table")
        last = parts[-1]
        if isinstance(last, int):
            if not isinstance(node, list) or last >= len(node):
                raise ConfigError(source=source, field=key, rule=f"index [{last}] is out of range")
            node[last] = value
        elif isinstance(node, dict):
            node[last] = value
        else:
            raise ConfigError(source=source, field=key, rule="is not a table")
    return data


def _child(node: Any, part: str | int) -> Any:
    if isinstance(part, int):
        return node[part] if isinstance(node, list) and part < len(node) else None
    return node.get(part) if isinstance(node, dict) else None
