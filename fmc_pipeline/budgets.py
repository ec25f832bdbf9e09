"""Plain caps on what one input may make the tool allocate, and the bounded JSON reader.

A few bytes of a hostile file can declare billions of elements (a count, a frame number, an
alias tree); every reader checks what is declared against these caps, and against the bytes
actually present, *before* it allocates. The defaults sit far above any face a studio ships
(a 700-shape, 50k-vertex head uses ~0.8 GB of shape memory) and far below what takes a farm
node down; ``--limit NAME=VALUE`` (every command) raises or lowers one for a run.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import json
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from .errors import AssetError, ConfigError, FmcError


@dataclass(frozen=True)
class Budgets:
    """file_mb: one input file; config_kb: a YAML config or a landmarks JSON;
    vertices / shapes / frames: counts;
    shape_memory_mb: dense shape deltas (shapes x vertices x 24 bytes) one asset may unpack;
    nesting: JSON/YAML depth; yaml_nodes: YAML nodes after aliases are expanded;
    digits: decimal digits of one integer."""

    file_mb: float = 4096.0
    config_kb: float = 1024.0
    vertices: int = 10_000_000
    shapes: int = 10_000
    frames: int = 1_000_000  # ~4.6 h at 60 fps, after skipped frames are filled
    shape_memory_mb: float = 4096.0
    nesting: int = 64
    yaml_nodes: int = 100_000
    digits: int = 30


# Budgets is frozen, so one shared default instance is safe (B039 is about mutable defaults).
_CURRENT: contextvars.ContextVar[Budgets] = contextvars.ContextVar(
    "fmc_budgets", default=Budgets())  # noqa: B039
NAMES = tuple(f.name for f in dataclasses.fields(Budgets))


def current() -> Budgets:
    return _CURRENT.get()


@contextlib.contextmanager
def using(budgets: Budgets) -> Iterator[Budgets]:
    token = _CURRENT.set(budgets)
    try:
        yield budgets
    finally:
        _CURRENT.reset(token)


def parse_limits(items: list[str] | None, flag: str = "--limit") -> Budgets:
    """``["frames=2000000", ...]`` -> Budgets; ConfigError naming the flag otherwise."""
    changes: dict[str, Any] = {}
    for item in items or []:
        name, _, value = item.partition("=")
        name = name.strip().replace("-", "_")
        if name not in NAMES:
            raise ConfigError(f"unknown limit {name!r} (limits: {', '.join(NAMES)})", field=flag)
        kind = type(getattr(Budgets(), name))
        try:
            number = kind(value)
        except ValueError:
            raise ConfigError(f"{name} must be a {kind.__name__}, got {value[:40]!r}",
                              field=flag) from None
        if not number > 0 or number != number or number == float("inf"):
            raise ConfigError(f"{name} must be a positive finite number", field=flag)
        changes[name] = number
    return dataclasses.replace(Budgets(), **changes)


def over(name: str, value: int | float, unit: str = "") -> str | None:
    """A message when ``value`` exceeds the budget ``name``, else None."""
    cap = getattr(current(), name)
    if value <= cap:
        return None
    return (f"{value:g}{unit} exceeds the {name} limit of {cap:g}{unit} (raise it with --limit "
            f"{name}=N if the input is trusted)")


def check(name: str, value: int | float, *, file: str | None, field: str | None,
          error: type[FmcError] = AssetError, unit: str = "") -> None:
    problem = over(name, value, unit)
    if problem:
        raise error(problem, file=file, field=field)


def check_shape_memory(shapes: int, vertices: int, *, file: str | None,
                       field: str | None = "blendshapes") -> None:
    """Before dense (vertices, 3) float64 deltas are made for ``shapes`` shapes."""
    check("shapes", shapes, file=file, field=field)
    check("vertices", vertices, file=file, field="vertices")
    check("shape_memory_mb", round(shapes * vertices * 24 / 2**20, 1), file=file, field=field,
          unit=" MB")


def json_depth_problem(value: Any) -> str | None:
    """Iteratively (a recursive walk is what the attacker wants): deeper than ``nesting``?"""
    cap = current().nesting
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict | list):
            if depth > cap:
                return f"nested deeper than the nesting limit of {cap}"
            children = item.values() if isinstance(item, dict) else item
            stack.extend((child, depth + 1) for child in children if isinstance(child, dict | list))
    return None


def _bounded_int(text: str) -> int:
    digits = len(text.lstrip("-"))
    cap = current().digits
    if digits > cap:
        raise _JsonLimit(f"an integer of {digits} digits exceeds the digits limit of {cap}")
    return int(text)


class _JsonLimit(ValueError):
    pass


def load_json(text: str | bytes, *, file: str | None, field: str | None = "(JSON)",
              error: type[FmcError] = AssetError, **hooks) -> Any:
    """json.loads under the nesting and digits caps: one-line ``error`` instead of a
    RecursionError or ValueError (Python's own int cap, 4300 digits, raises one)."""
    try:
        document = json.loads(text, parse_int=_bounded_int, **hooks)
    except json.JSONDecodeError as exc:
        raise error(f"invalid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
                    file=file, field=field) from None
    except RecursionError:
        raise error(f"nested deeper than the nesting limit of {current().nesting}", file=file,
                    field=field) from None
    except _JsonLimit as exc:
        raise error(str(exc), file=file, field=field) from None
    except ValueError as exc:  # int/float conversion limits inside the decoder
        raise error(f"invalid JSON: {exc}", file=file, field=field) from None
    problem = json_depth_problem(document)
    if problem:
        raise error(problem, file=file, field=field)
    return document
