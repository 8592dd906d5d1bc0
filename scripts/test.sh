#!/usr/bin/env bash
# The whole test suite, from a fresh clone: a Python environment with pycocotools for
# the COCO check (target/pyenv, made once), then every Rust test in the release profile
# (the same profile as the binaries, so one build serves both).
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/pyenv
if ! "$venv/bin/python" -c "import pycocotools, numpy, PIL" 2>/dev/null; then
  echo "setting up $venv (pycocotools, numpy, pillow)" >&2
  python3 -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r scripts/requirements-test.txt
fi
export SOLE_TEST_PYTHON="$PWD/$venv/bin/python"
exec cargo test --release --workspace --locked "$@"
