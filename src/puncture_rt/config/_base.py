"""Shared pydantic base and the TOML loader that turns every failure into one ConfigError."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

from puncture_rt.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


class Model(BaseModel):
    """Frozen model that rejects unknown keys."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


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
    if first["type"] == "extra_forbidden":
        msg = "unknown key (not part of the schema)"
    elif first["type"] == "missing":
        msg = "required field is missing"
    if "input" in first and first["type"] not in ("missing", "extra_forbidden"):
        inp = first["input"]
        if not isinstance(inp, dict | list):
            msg = f"{msg} (got {inp!r})"
    more = len(errors) - 1
    if more:
        msg += f" (and {more} more error{'s' if more > 1 else ''})"
    return ConfigError(source=source, field=_loc(tuple(first["loc"])), rule=msg)


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, raising ConfigError (never a traceback) on any failure."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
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


def validate(model: type[M], data: dict[str, Any], *, source: str | Path) -> M:
    """Validate ``data`` against ``model``; errors become a ConfigError naming ``source``."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise config_error_from_validation(exc, source=source) from None


def apply_overrides(data: dict[str, Any], overrides: list[str], *, source: str) -> dict[str, Any]:
    """Apply ``key.path=value`` overrides (value parsed as a TOML value) to a raw dict.

    ``--set impedance.k_f=1`` and ``--set 'controller="tdic"'`` both work; a value that is
    not valid TOML is taken as a plain string.
    """
    for item in overrides:
        if "=" not in item:
            raise ConfigError(source=source, field=item, rule="override must look like key.path=value")
        key, raw = item.split("=", 1)
        key = key.strip()
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(source=source, field=key, rule=f"{part!r} is not a table")
            node = child
        node[parts[-1]] = value
    return data
