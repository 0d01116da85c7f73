"""The installed scenario files, found without loading them (no numerics: ``rrsa scenarios``).

:mod:`rrsa_hil.config.scenario` reads and validates them, which needs every node's parameter
classes (numpy); listing their names needs only the folder.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def scenario_dir() -> Path:
    """Folder of the installed scenarios."""
    return Path(str(resources.files('rrsa_hil.config') / 'scenarios'))


def available() -> list[str]:
    """Names of the installed scenarios."""
    return sorted(p.stem for p in scenario_dir().glob('*.yaml'))
