"""In-process engine, scenarios, CLI (rrsa), recorder and studies of the RRSA HIL bench.

Subpackages, each importing only those below it (scripts/check_layers.py enforces it):
cli > tools > (graph | studies | nodes) > analysis > bag > sim > config > (errors, output).
"""

from __future__ import annotations

#: The distribution whose version is the project's (setup.py and package.xml hold the same number).
DISTRIBUTION = 'rrsa_hil'


def version() -> str:
    """The installed rrsa_hil version (its package metadata, from setup.py): what ``rrsa --version``
    prints and every run marks its folder with; ``'unknown'`` in a source tree never installed."""
    # Every entry point imports this package first, before it can catch a Ctrl-C (the run script's
    # launcher catches it from its own first line): the less it loads, the smaller that window.
    import importlib.metadata  # lazy: see above

    try:
        return importlib.metadata.version(DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        return 'unknown'
