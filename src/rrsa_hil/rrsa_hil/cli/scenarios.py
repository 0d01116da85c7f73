"""``rrsa scenarios``: the installed scenarios' names, one a line (imports no numerics: starts at once)."""

from __future__ import annotations

import argparse

from rrsa_hil.config.installed import available


def add_arguments(p: argparse.ArgumentParser) -> None:
    """No options."""


def cmd_scenarios(args: argparse.Namespace) -> int:
    for name in available():
        print(name)
    return 0
