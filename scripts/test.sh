#!/usr/bin/env bash
# The README's test command: install waterseg with its dev extras (torch pinned by constraints.txt)
# and run the whole test suite. .ci/run calls this script, so the two cannot drift apart.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install -q -c constraints.txt -e ".[dev,fastsam,nn,nn-large,onnx,openvino,ray]"
set +e
python3 -m pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "error: pytest collected no tests (exit 5); the suite must never be empty" >&2
  exit 1
fi
exit "$rc"
