#!/usr/bin/env bash
# Install everything the tests need into .venv (created if missing) and run the test suite.
# This is the README's test command and what .ci/run calls. Extra args go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
export PIP_DISABLE_PIP_VERSION_CHECK=1
# No test needs torch yet. When one does: 'pip install torch==2.13.0' (the CPU wheel on local
# disk) must come first, before anything that depends on torch pulls a CUDA build.
python -m pip install -q -e ".[test]"
export NO_ALBUMENTATIONS_UPDATE=1 MPLBACKEND=Agg HF_HUB_OFFLINE=1 FIFTYONE_DO_NOT_TRACK=true
set +e
python -m pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "pytest collected no tests: treating that as a failure" >&2
  exit 1
fi
exit "$rc"
