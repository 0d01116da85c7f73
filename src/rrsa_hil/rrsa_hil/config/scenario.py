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
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from rrsa_hil.config.installed import available, scenario_dir  # re-exported: scenario.available()
from rrsa_hil.config.run import NODE_PARAMS, RUN_KEYS, RunConfig, build_config
from rrsa_hil.errors import HilError, HilParameterError
from rrsa_msgs_py.params import ParameterError

TOP_KEYS = ('name', 'description', *RUN_KEYS, 'parameters')


class ScenarioError(HilError):
    """A scenario file or name is invalid."""


def resolve(name_or_path: str) -> Path:
    """An installed scenario by name, or a path to a YAML file."""
    p = Path(name_or_path)
    if p.suffix in ('.yaml', '.yml') or p.exists():
        if p.is_dir():
            msg = f'scenario file {p} is a directory, not a file'
            raise ScenarioError(msg)
        if not p.is_file():
            msg = f'scenario file {p} not found'
            raise ScenarioError(msg)
        return p
    cand = scenario_dir() / f'{name_or_path}.yaml'
    if not cand.is_file():
        msg = f'unknown scenario {name_or_path!r}; available: {", ".join(available())}'
        raise ScenarioError(msg)
    return cand


def read_yaml(path: Path, what: str) -> Any:
    """The YAML document of ``path``; :class:`ScenarioError` naming ``what`` and the path, in one line,
    when it is a folder, cannot be read, is not UTF-8 text (a binary file) or not valid YAML."""
    try:
        raw = path.read_bytes()
    except IsADirectoryError:
        msg = f'{what} {path} is a directory, not a file'
        raise ScenarioError(msg) from None
    except OSError as exc:
        msg = f'{what} {path} cannot be read: {exc.strerror or exc}'
        raise ScenarioError(msg) from None
    try:
        text = raw.decode('utf-8')
    except UnicodeDecodeError as exc:
        msg = f'{what} {path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}): not a YAML file?'
        raise ScenarioError(msg) from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        # One line: PyYAML's own text spans several (context, caret, problem).
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark is not None else ''
        problem = ' '.join(str(getattr(exc, 'problem', None) or exc).split())
        msg = f'{what} {path}: not valid YAML ({problem}{where})'
        raise ScenarioError(msg) from None


def load_values(path: Path) -> tuple[str, dict[str, Any]]:
    """(name, flat node.parameter values) of a scenario file."""
    data = read_yaml(path, 'scenario')
    if not isinstance(data, dict):
        msg = f'scenario {path}: top level must be a mapping of fields ({", ".join(TOP_KEYS)})'
        raise ScenarioError(msg)
    for key in data:
        if key not in TOP_KEYS:
            msg = f'scenario {path}: unknown field {key!r} (allowed: {", ".join(TOP_KEYS)})'
            raise ScenarioError(msg)
    values: dict[str, Any] = {k: data[k] for k in RUN_KEYS if k in data}
    params = data.get('parameters') or {}
    if not isinstance(params, dict):
        msg = f'scenario {path}: field parameters must map node names to parameter mappings'
        raise ScenarioError(msg)
    for node, fields in params.items():
        if node not in NODE_PARAMS:
            msg = f'scenario {path}: field parameters.{node}: unknown node (nodes: {", ".join(NODE_PARAMS)})'
            raise ScenarioError(msg)
        if not isinstance(fields, dict):
            msg = f'scenario {path}: field parameters.{node} must be a mapping of parameter: value'
            raise ScenarioError(msg)
        for field, val in fields.items():
            values[f'{node}.{field}'] = val
    return str(data.get('name', path.stem)), values


def load(name_or_path: str, overrides: Mapping[str, Any] | None = None, extra: Sequence[tuple[str, Any]] = ()) -> RunConfig:
    """The run configuration of a scenario with ``overrides`` (``node.parameter`` -> value) applied.

    An invalid value is refused naming the scenario as it was given (``scenario FILE|NAME: ...``, a
    file by its path, not by its ``name:`` field) and the parameter."""
    path = resolve(name_or_path)
    name, values = load_values(path)
    values.update(overrides or {})
    values.update(dict(extra))
    try:
        return build_config(values, name)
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
    if not p.exists():
        msg = f'parameter file {p} not found'
        raise ScenarioError(msg)
    data = read_yaml(p, 'parameter file')
    if not isinstance(data, dict):
        msg = f'parameter file {p}: top level must map node names ({", ".join(NODE_PARAMS)}) to parameters'
        raise ScenarioError(msg)
    out: dict[str, Any] = {}
    for node, body in data.items():
        if node not in NODE_PARAMS:
            msg = f'parameter file {p}: unknown node {node!r} (nodes: {", ".join(NODE_PARAMS)})'
            raise ScenarioError(msg)
        fields = body
        if isinstance(body, dict) and 'ros__parameters' in body:
            extra = [str(k) for k in body if k != 'ros__parameters']
            if extra:
                msg = f'parameter file {p}: {node} has keys beside ros__parameters: {", ".join(extra)}'
                raise ScenarioError(msg)
            fields = body['ros__parameters']
        if not isinstance(fields, dict):
            msg = f'parameter file {p}: {node} must map parameter names to values'
            raise ScenarioError(msg)
        specs = NODE_PARAMS[node].specs()
        for field, val in fields.items():
            if field not in specs:
                msg = f'parameter file {p}: unknown parameter {node}.{field} ({node} has: {", ".join(specs)})'
                raise ScenarioError(msg)
            _check_value(p, node, str(field), val)
            out[f'{node}.{field}'] = val
    return out


def _check_value(path: Path, node: str, field: str, value: Any) -> None:
    """Type and range of one value of a parameter file (the file named when wrong): a wrong value found
    only when the scenario is applied would be blamed on the scenario or the command line."""
    cls = NODE_PARAMS[node]
    types = {f.name: f.type for f in dataclasses.fields(cls)}
    try:
        cls()._validate_field(field, types[field], cls.specs()[field][1], value)
    except ParameterError as exc:
        msg = f'parameter file {path}: {exc}'
        raise ScenarioError(msg) from None
