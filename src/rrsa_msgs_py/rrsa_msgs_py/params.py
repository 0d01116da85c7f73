"""Self-validating parameter dataclasses shared by every core and node.

Pure standard library (no rclpy): the cores build their parameter objects from it, and the
nodes read the same field metadata to declare ROS parameters with descriptors. A field is
declared with :func:`param`; a frozen dataclass deriving from :class:`ParamSet` validates
every field (type, finiteness, range, choices) in ``__post_init__`` and then calls the
optional cross-field hook ``_check``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

from rrsa_msgs_py.oneline import shown


class ParameterError(ValueError):
    """A parameter value is invalid; the message names the parameter and the reason."""


@dataclass(frozen=True)
class ParamSpec:
    """Metadata of one parameter: what a ROS ParameterDescriptor needs."""

    description: str
    units: str = ''
    lo: float | None = None
    hi: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] | None = None
    #: lo is exclusive (value must be > lo) when True.
    lo_open: bool = False


def param(
    default: Any,
    description: str,
    units: str = '',
    *,
    lo: float | None = None,
    hi: float | None = None,
    read_only: bool = False,
    choices: tuple[str, ...] | None = None,
    lo_open: bool = False,
) -> Any:
    """Declare a dataclass field with its parameter metadata."""
    spec = ParamSpec(description, units, lo, hi, read_only, choices, lo_open)
    return dataclasses.field(default=default, metadata={'spec': spec})


T = TypeVar('T', bound='ParamSet')


@dataclass(frozen=True)
class ParamSet:
    """Base of the frozen, self-validating parameter dataclasses."""

    #: Error class raised on invalid values; packages set their own subclass.
    error: ClassVar[type[ParameterError]] = ParameterError
    #: Node (ROS) name the fields belong to, used in messages: ``node.field``.
    prefix: ClassVar[str] = ''

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            spec = f.metadata.get('spec')
            if spec is None:
                continue
            value = getattr(self, f.name)
            fixed = self._validate_field(f.name, f.type, spec, value)
            if fixed is not value:
                object.__setattr__(self, f.name, fixed)
        self._check()

    def _check(self) -> None:
        """Cross-field checks; override and raise ``self.fail(name, reason)``."""

    def fail(self, name: str, reason: str) -> ParameterError:
        """Build the package's error for field ``name``."""
        full = f'{self.prefix}.{name}' if self.prefix else name
        msg = f'invalid parameter {full}: {reason}'
        return self.error(msg)

    def _validate_field(self, name: str, typ: Any, spec: ParamSpec, value: Any) -> Any:
        kind = typ if isinstance(typ, str) else getattr(typ, '__name__', str(typ))
        if kind == 'float':
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.fail(name, f'expected a number, got {type(value).__name__} {shown(value)}')
            value = float(value)
            if not math.isfinite(value):
                raise self.fail(name, f'must be finite, got {shown(value)}')
        elif kind == 'int':
            if isinstance(value, bool) or not isinstance(value, int):
                if isinstance(value, float) and value.is_integer():
                    value = int(value)
                else:
                    raise self.fail(name, f'expected an integer, got {type(value).__name__} {shown(value)}')
        elif kind == 'bool':
            if not isinstance(value, bool):
                raise self.fail(name, f'expected true or false, got {shown(value)}')
        elif kind == 'str' and not isinstance(value, str):
            raise self.fail(name, f'expected a string, got {type(value).__name__} {shown(value)}')
        if spec.choices is not None and value not in spec.choices:
            raise self.fail(name, f'must be one of {", ".join(spec.choices)}, got {shown(value)}')
        if kind in ('float', 'int'):
            unit = f' {spec.units}' if spec.units else ''
            if spec.lo is not None:
                if spec.lo_open and not value > spec.lo:
                    raise self.fail(name, f'must be > {spec.lo:g}{unit}, got {value:g}')
                if not spec.lo_open and not value >= spec.lo:
                    raise self.fail(name, f'must be >= {spec.lo:g}{unit}, got {value:g}')
            if spec.hi is not None and not value <= spec.hi:
                raise self.fail(name, f'must be <= {spec.hi:g}{unit}, got {value:g}')
        return value

    @classmethod
    def specs(cls) -> dict[str, tuple[Any, ParamSpec]]:
        """Field name -> (default, spec) for every declared parameter."""
        out: dict[str, tuple[Any, ParamSpec]] = {}
        for f in dataclasses.fields(cls):
            spec = f.metadata.get('spec')
            if spec is not None:
                out[f.name] = (f.default, spec)
        return out

    def replace(self: T, **changes: Any) -> T:
        """A validated copy with ``changes`` applied; unknown names are refused."""
        known = self.specs()
        for name in changes:
            if name not in known:
                raise self.fail(name, 'unknown parameter')
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """Field name -> value."""
        return {name: getattr(self, name) for name in self.specs()}


def coerce(text: str) -> Any:
    """Parse a command-line value (``--set name=value``): bool, int, float or string."""
    low = text.strip().lower()
    if low in ('true', 'false'):
        return low == 'true'
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text
