"""Scenario files: YAML installed with rrsa_hil, validated field by field.

Format::

    name: iso_b_70                 # optional, defaults to the file stem
    description: ...               # optional
    mode: hil | vehicle
    duration: 30.0                 # s
    vehicle: jeep | stelvio
    seed: 1                        # ISO road seed
    parameters:                    # node -> {parameter: value}, same names as the graph
      road_profile: {kind: iso, iso_class: B, speed_kmh: 70.0}
      bench_plant: {damping: 1000.0}

A malformed file (not there, a folder, unreadable, not UTF-8 text, not YAML, a bad field or
value) is refused with a :class:`ScenarioError` naming the file and the field.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from rrsa_hil.config.installed import available, scenario_dir  # re-exported: scenario.available()
from rrsa_hil.config.run import NODE_PARAMS, RUN_KEYS, RunConfig, build_config
from rrsa_hil.errors import HilError, HilParameterError
from rrsa_msgs_py.oneline import cut, one_line, shown
from rrsa_msgs_py.params import ParameterError
from rrsa_msgs_py.textfiles import InputFileError, load_yaml_lines

TOP_KEYS = ('name', 'description', *RUN_KEYS, 'parameters')


class ScenarioError(HilError):
    """A scenario file or name is invalid."""


def _key(key: Any) -> str:
    """A key of a file for an error line: a string as it is, shortened; anything else as its repr, shortened."""
    return cut(one_line(key)) if isinstance(key, str) else shown(key)


def resolve(name_or_path: str) -> Path:
    """An installed scenario by name, or a path to a YAML file (refused in one line, :class:`ScenarioError`,
    when it is neither: a name or path that cannot even be looked up, too long or with a NUL, included)."""
    p = Path(name_or_path)
    try:
        if p.suffix in ('.yaml', '.yml') or p.exists():
            if p.is_dir():
                msg = f'scenario file {p} is a directory, not a file'
                raise ScenarioError(msg)
            if not p.is_file():
                msg = f'scenario file {p} not found'
                raise ScenarioError(msg)
            return p
        cand = scenario_dir() / f'{name_or_path}.yaml'
        found = cand.is_file()
    except (OSError, ValueError) as exc:
        msg = f'scenario {shown(name_or_path)}: cannot be looked up ({shown(getattr(exc, "strerror", None) or str(exc))})'
        raise ScenarioError(msg) from None
    if not found:
        msg = f'unknown scenario {shown(name_or_path)}; available: {", ".join(available())}'
        raise ScenarioError(msg)
    return cand


def read_yaml(path: Path, what: str) -> Any:
    """The YAML document of ``path`` through the one hardened reader (:func:`rrsa_msgs_py.textfiles.load_yaml`:
    no anchors or aliases, bounded size, depth and values); :class:`ScenarioError` naming ``what`` and the
    path, in one line, when it is missing, a folder, cannot be read, too large, not UTF-8 text (a binary
    file) or not valid YAML."""
    return read_yaml_lines(path, what)[0]


def read_yaml_lines(path: Path, what: str) -> tuple[Any, Callable[..., str]]:
    """:func:`read_yaml` and ``at(*keys)``: ``' (line N)'``, the line of that key in the file ('' if unknown),
    for the end of an error line."""
    try:
        data, lines = load_yaml_lines(path, what)
    except InputFileError as exc:
        raise ScenarioError(str(exc)) from None

    def at(*keys: Any) -> str:
        line = lines.get(tuple(str(k) for k in keys))
        return f' (line {line})' if line else ''

    return data, at


def _check_run_value(path: Path, key: str, value: Any, where: str) -> None:
    """One run-level value of a scenario (``duration``, ``mode``, ...) checked on its own, the file and
    the line named when wrong."""
    try:
        build_config({key: value})
    except HilParameterError as exc:
        msg = f'scenario {path}: {exc}{where}'
        raise ScenarioError(msg) from None


def load_values(path: Path) -> tuple[str, dict[str, Any]]:
    """(name, flat node.parameter values) of a scenario file, each value checked on its own (type and
    range; the file and the line named when wrong). Checks across values are made when they are applied."""
    data, at = read_yaml_lines(path, 'scenario')
    if not isinstance(data, dict):
        msg = f'scenario {path}: top level must be a mapping of fields ({", ".join(TOP_KEYS)})'
        raise ScenarioError(msg)
    for key in data:
        if key not in TOP_KEYS:
            msg = f'scenario {path}: unknown field {shown(key)} (allowed: {", ".join(TOP_KEYS)}){at(key)}'
            raise ScenarioError(msg)
    values: dict[str, Any] = {k: data[k] for k in RUN_KEYS if k in data}
    for key, val in values.items():
        _check_run_value(path, key, val, at(key))
    params = data.get('parameters') or {}
    if not isinstance(params, dict):
        msg = f'scenario {path}: field parameters must map node names to parameter mappings{at("parameters")}'
        raise ScenarioError(msg)
    for node, fields in params.items():
        if node not in NODE_PARAMS:
            msg = (
                f'scenario {path}: field parameters.{_key(node)}: unknown node (nodes: {", ".join(NODE_PARAMS)})'
                f'{at("parameters", node)}'
            )
            raise ScenarioError(msg)
        if not isinstance(fields, dict):
            msg = f'scenario {path}: field parameters.{node} must be a mapping of parameter: value{at("parameters", node)}'
            raise ScenarioError(msg)
        specs = NODE_PARAMS[node].specs()
        for field, val in fields.items():
            where = at('parameters', node, field)
            if field not in specs:
                # The words of build_config's refusal of the same name from --set, and the line.
                msg = f'scenario {path}: unknown parameter {shown(f"{node}.{field}")}; {node} has: {", ".join(specs)}{where}'
                raise ScenarioError(msg)
            _check_value(f'scenario {path}', node, str(field), val, where)
            values[f'{node}.{field}'] = val
    return str(data.get('name', path.stem)), values


def load(
    name_or_path: str,
    overrides: Mapping[str, Any] | None = None,
    extra: Sequence[tuple[str, Any]] = (),
    *,
    check_files: bool = True,
) -> RunConfig:
    """The run configuration of a scenario with ``overrides`` (``node.parameter`` -> value) applied.

    An invalid value is refused naming the scenario as it was given (``scenario FILE|NAME: ...``, a
    file by its path, not by its ``name:`` field) and the parameter. ``check_files``: see
    :func:`~rrsa_hil.config.run.build_config`."""
    path = resolve(name_or_path)
    name, values = load_values(path)
    values.update(overrides or {})
    values.update(dict(extra))
    try:
        return build_config(values, name, check_files=check_files)
    except HilParameterError as exc:
        msg = f'scenario {name_or_path}: {exc}'
        raise ScenarioError(msg) from None


def load_params_file(path: str | Path) -> dict[str, Any]:
    """Flat ``node.parameter`` overrides from a parameter file, validated against the nodes' parameters.

    Format: the run's params.yaml structure, ``node: {ros__parameters: {parameter: value}}`` (what
    ``rrsa identify`` writes), or the shorter ``node: {parameter: value}``. A file that is no such
    mapping, an unknown node, an unknown parameter or a value of the wrong type or out of its range is
    refused with a :class:`ScenarioError` naming the file and the key; checks across parameters are
    made when the values are applied (:func:`load`).
    """
    p = Path(path)
    data, at = read_yaml_lines(p, 'parameter file')
    if not isinstance(data, dict):
        msg = f'parameter file {p}: top level must map node names ({", ".join(NODE_PARAMS)}) to parameters'
        raise ScenarioError(msg)
    out: dict[str, Any] = {}
    for node, body in data.items():
        if node not in NODE_PARAMS:
            msg = f'parameter file {p}: unknown node {shown(node)} (nodes: {", ".join(NODE_PARAMS)}){at(node)}'
            raise ScenarioError(msg)
        fields: Any = body
        keys: tuple[Any, ...] = (node,)  # the keys down to the parameters' mapping, for their lines
        if isinstance(body, dict) and 'ros__parameters' in body:
            extra = [str(k) for k in body if k != 'ros__parameters']
            if extra:
                msg = f'parameter file {p}: {node} has keys beside ros__parameters: {shown(", ".join(extra))}{at(node)}'
                raise ScenarioError(msg)
            fields, keys = body['ros__parameters'], (node, 'ros__parameters')
        if not isinstance(fields, dict):
            msg = f'parameter file {p}: {node} must map parameter names to values{at(*keys)}'
            raise ScenarioError(msg)
        specs = NODE_PARAMS[node].specs()
        for field, val in fields.items():
            if field not in specs:
                msg = (
                    f'parameter file {p}: unknown parameter {node}.{_key(field)} ({node} has: {", ".join(specs)})'
                    f'{at(*keys, field)}'
                )
                raise ScenarioError(msg)
            _check_value(f'parameter file {p}', node, str(field), val, at(*keys, field))
            out[f'{node}.{field}'] = val
    return out


def _check_value(source: str, node: str, field: str, value: Any, where: str = '') -> None:
    """Type and range of one value of a file (``source``: 'parameter file PATH', 'scenario PATH'; ``where``:
    its line, for the end of the message): a wrong value found only when the scenario is applied would be
    blamed on the scenario or the command line."""
    cls = NODE_PARAMS[node]
    types = {f.name: f.type for f in dataclasses.fields(cls)}
    try:
        cls()._validate_field(field, types[field], cls.specs()[field][1], value)
    except ParameterError as exc:
        msg = f'{source}: {exc}{where}'
        raise ScenarioError(msg) from None
