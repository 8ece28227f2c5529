#!/usr/bin/env bash
# Rebuild the shipped INT8 appearance network (src/waterseg/weights/appearance-lite0-fpn-int8.onnx) from the
# shipped weights: run it whenever appearance-lite0-fpn.pt changes (tests/models/test_int8.py checks the two
# match). Calibration: 61 photos evenly spaced over oasis-dev (MIT licence, the float weights' own training
# photos), so the calibration adds no dataset's terms to the weights'; their ids are in the file's metadata,
# and benchmarks/bench_int8.py scores agreement on the other oasis-dev photos and on MaSTr1325 val.
# Needs the nn, onnx and openvino extras and ../shared/realdata (or REALDATA=...).
set -euo pipefail
cd "$(dirname "$0")/.."
realdata="${REALDATA:-../shared/realdata}"
waterseg export onnx --model appearance --int8 --quantizer nncf --calibration-frames 61 \
  --calibration "oasis:${realdata}/oasis-dev" \
  --out src/waterseg/weights/appearance-lite0-fpn-int8.onnx
