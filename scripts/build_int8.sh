#!/usr/bin/env bash
# Rebuild the shipped INT8 appearance network (src/waterseg/weights/appearance-lite0-fpn-int8.onnx) from the
# shipped weights: run it whenever appearance-lite0-fpn.pt changes (tests/appearance/test_int8.py checks
# the two match). Calibration: 64 frames evenly spaced over MaSTr1325's train split, less the three
# frames mastr1325-samples holds (the gate scores them); no benchmark scores a MaSTr1325 train frame.
# Needs the nn, onnx and openvino extras and ../shared/realdata (or REALDATA=...).
set -euo pipefail
cd "$(dirname "$0")/.."
realdata="${REALDATA:-../shared/realdata}"
waterseg export onnx --model appearance --int8 --quantizer nncf --calibration-frames 64 \
  --calibration "mastr1325:${realdata}/mastr1325?split=train&exclude=0757,0570,0483" \
  --out src/waterseg/weights/appearance-lite0-fpn-int8.onnx
