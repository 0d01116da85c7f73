#!/usr/bin/env bash
# Build the manual (README + docs/ + the cores' API reference) into site/ with warnings as errors.
#   scripts/build_docs.sh            then open site/docs/index.html
#   scripts/build_docs.sh OUTDIR     another output folder
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh >&2
out=${1:-site}
exec .venv/bin/python -m sphinx -b html -W --keep-going -q -c docs -d "$out/.doctrees" . "$out"
