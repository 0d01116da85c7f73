"""ROS parameters of a graph node from the core parameter dataclasses (:mod:`rrsa_msgs_py.params`).

:func:`descriptor` turns one dataclass field into a ROS descriptor (description with units,
range, read-only for structural ones). :class:`SectionNode` declares whole dataclasses as
*sections* and accepts a change only if the dataclass rebuilds with it (the reason is returned
otherwise and the old value stays); an accepted change is *pending* until the node takes it
(:meth:`SectionNode.take_pending`, at the start of its next step), so it acts from a
well-defined step that the node reports.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..params import ParameterError, ParamSet, ParamSpec

#: A section's parameter dataclass.
P = TypeVar('P', bound=ParamSet)
_TYPES = {
    'float': ParameterType.PARAMETER_DOUBLE,
    'int': ParameterType.PARAMETER_INTEGER,
    'bool': ParameterType.PARAMETER_BOOL,
    'str': ParameterType.PARAMETER_STRING,
}


def descriptor(name: str, typ: str, spec: ParamSpec) -> ParameterDescriptor:
    """ROS descriptor of one dataclass field."""
    units = f' [{spec.units}]' if spec.units else ''
    choices = f' (one of: {", ".join(spec.choices)})' if spec.choices else ''
    d = ParameterDescriptor(
        name=name, type=_TYPES[typ], description=f'{spec.description}{units}{choices}', read_only=spec.read_only
    )
    if typ == 'float' and (spec.lo is not None or spec.hi is not None):
        d.floating_point_range = [
            FloatingPointRange(
                from_value=float(spec.lo) if spec.lo is not None else -sys.float_info.max,
                to_value=float(spec.hi) if spec.hi is not None else sys.float_info.max,
                step=0.0,
            )
        ]
    elif typ == 'int' and (spec.lo is not None or spec.hi is not None):
        d.integer_range = [
            IntegerRange(
                from_value=int(spec.lo) if spec.lo is not None else -(2**62),
                to_value=int(spec.hi) if spec.hi is not None else 2**62,
                step=0,
            )
        ]
    return d


def _type_name(cls: type[ParamSet], field: str) -> str:
    for f in dataclasses.fields(cls):
        if f.name == field:
            return f.type if isinstance(f.type, str) else f.type.__name__
    raise KeyError(field)


def _as(cls: type[P], inst: ParamSet) -> P:
    """``inst`` typed as ``cls`` (a section asked for with another class is a programming error)."""
    if not isinstance(inst, cls):
        msg = f'the section holds {type(inst).__name__}, not {cls.__name__}'
        raise TypeError(msg)
    return inst


class SectionNode(Node):
    """A node whose parameters come in sections, each one core dataclass (``declare_section``)."""

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self._sections: dict[str, ParamSet] = {}
        self._owner: dict[str, str] = {}
        self._pending: dict[str, ParamSet] = {}
        # As rclpy's docs and ros2/demos: the on-set callback only validates, the post-set
        # callback (called once the values are set) acts on them.
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._post_set_parameters)

    def declare_section(self, key: str, cls: type[P], base: P | None = None, runtime: bool = False) -> P:
        """Declare every field of ``cls`` (defaults from ``base`` when given); return the instance.

        ``runtime``: the node applies changes of this section while running (it takes them with
        :meth:`take_pending`); otherwise every field is read-only (a change would never act).
        """
        base = base if base is not None else cls()
        for name, (_, spec) in cls.specs().items():
            if name in self._owner:
                continue
            desc = descriptor(name, _type_name(cls, name), spec)
            desc.read_only = spec.read_only or not runtime
            self.declare_parameter(name, getattr(base, name), desc)
            self._owner[name] = key
        values = {n: self.get_parameter(n).value for n in cls.specs()}
        inst = base.replace(**values)
        self._sections[key] = inst
        return inst

    def section(self, key: str, cls: type[P]) -> P:
        """The parameters of section ``key`` as the node applies them now (pending changes not included)."""
        return _as(cls, self._sections[key])

    def _changes(self, params: list[Parameter]) -> dict[str, dict[str, Any]]:
        """Section -> {field: new value} of the section parameters among ``params``."""
        by_section: dict[str, dict[str, Any]] = {}
        for p in params:
            key = self._owner.get(p.name)
            if key is not None:
                by_section.setdefault(key, {})[p.name] = p.value
        return by_section

    def _rebuilt(self, key: str, changes: dict[str, Any]) -> ParamSet:
        """Section ``key`` with ``changes`` on top of what is pending or applied (raises if invalid)."""
        return self._pending.get(key, self._sections[key]).replace(**changes)

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate only: accept a change if its section's dataclass rebuilds with it."""
        for key, changes in self._changes(params).items():
            for name, value in changes.items():
                if isinstance(value, float) and not math.isfinite(value):
                    return SetParametersResult(successful=False, reason=f'{self.get_name()}.{name} must be finite, got {value}')
            try:
                self._rebuilt(key, changes)
            except ParameterError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            except (TypeError, ValueError) as exc:
                return SetParametersResult(successful=False, reason=f'{self.get_name()}: {exc}')
        return SetParametersResult(successful=True)

    def _post_set_parameters(self, params: list[Parameter]) -> None:
        """The side effect of an accepted change: stage it; it acts from the node's next step."""
        for key, changes in self._changes(params).items():
            self._pending[key] = self._rebuilt(key, changes)

    def take_pending(self, key: str, cls: type[P]) -> P | None:
        """The accepted change of section ``key`` not applied yet (None if there is none).

        The caller applies it now: from here on it is the section's value.
        """
        inst = self._pending.pop(key, None)
        if inst is None:
            return None
        self._sections[key] = inst
        return _as(cls, inst)
