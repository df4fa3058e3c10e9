#!/usr/bin/env bash
# The GPU path of geoloc, checked in one run on a CUDA machine; the last line is one JSON object.
#
#   scripts/gpu-check.sh                 on the GPU machine (any folder; it finds the repository)
#   scripts/gpu-check.sh --fetch-wheels  beforehand, on a machine that reaches PyPI: downloads
#                                        the wheels a bare GPU machine lacks into .whl/
#
# Environment: it needs a python3 with a CUDA build of torch and torchvision (PYTHON=... picks
# another). It creates no virtual environment (a venv made from an image's python can lose its
# torch) and installs nothing into that python: geoloc runs from the repository (PYTHONPATH),
# and a package it lacks (kornia, kornia_rs, pypose; gtsam, which the PoseGraph tests import)
# is installed into a private folder ($GEOLOC_SITE) from the wheels in .whl/ ($GEOLOC_WHEELS),
# which needs no network, else from the package index. Versions are requirements/constraints.txt's.
#
# What it runs, most important first, each part under its own time limit and all of them under
# $GEOLOC_CHECK_BUDGET_S (default 450 s; about 8 minutes with the set-up on one H100):
#   train      training steps/s, frames/s and peak memory of SeqRelocNet at the paper's size
#              (16 clips x 7 frames, 256x320, ResNet34) in fp32 and bf16, and bf16 inference
#              frames/s of the network (benchmarks/train_throughput.py)
#   posegraph  the CUDA tests of PoseGraph (pytest -q -k cuda tests/geometry)
#   agreement  50 training steps of configs/tiny.yaml on the CPU and on the GPU, loss curves
#              compared step by step (benchmarks/device_agreement.py)
#   data       frames/s of the data path with and without the frame cache, the batched
#              transform on the GPU and a training step beside them (benchmarks/data_throughput.py)
#   compile    the bf16 training step under torch.compile (train.compile), compile time apart
# Each part's log is kept in $GEOLOC_CHECK_LOGS (default /tmp/geoloc-gpu-check).
# GEOLOC_CHECK_DEVICE=cpu runs the same parts small on the CPU (no compile): a rehearsal of the
# script on a machine without a GPU, whose figures mean nothing.
set -uo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
py=${PYTHON:-python3}
wheels=${GEOLOC_WHEELS:-$root/.whl}
site=${GEOLOC_SITE:-${TMPDIR:-/tmp}/geoloc-gpu-site}
logs=${GEOLOC_CHECK_LOGS:-${TMPDIR:-/tmp}/geoloc-gpu-check}
budget=${GEOLOC_CHECK_BUDGET_S:-450}
device=${GEOLOC_CHECK_DEVICE:-cuda}
# import name -> distribution name in requirements/constraints.txt
modules=(kornia kornia_rs pypose gtsam)

pin() { grep -i "^$1==" "$root/requirements/constraints.txt" || echo "$1"; }

if [ "${1:-}" = "--fetch-wheels" ]; then
    mkdir -p "$wheels"
    pins=(); for m in "${modules[@]}"; do pins+=("$(pin "$m")"); done
    exec "$py" -m pip download --no-deps --only-binary=:all: \
        --python-version "${GEOLOC_WHEEL_PYTHON:-3.12}" --implementation cp \
        --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
        --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
        -d "$wheels" "${pins[@]}"
fi
if [ $# -gt 0 ]; then
    echo "usage: scripts/gpu-check.sh [--fetch-wheels]" >&2
    exit 2
fi

started=$(date +%s)
mkdir -p "$logs"
rm -f "$logs"/*.json "$logs"/*.log
export PYTHONPATH="$root:$site${PYTHONPATH:+:$PYTHONPATH}"
export PYTHONUNBUFFERED=1
cd "$root"

fail() {  # one JSON line saying why nothing was measured
    "$py" -c 'import json, sys; print(json.dumps({"check": "geoloc-gpu", "error": sys.argv[1]}))' "$1"
    exit 1
}

if [ "$device" = cuda ]; then
    "$py" -c "import torch, torchvision; assert torch.cuda.is_available()" 2> "$logs/setup.log" ||
        fail "$py has no CUDA torch or torchvision, or sees no GPU: $(tail -n 1 "$logs/setup.log")"
fi
missing=()
for m in "${modules[@]}"; do "$py" -c "import $m" 2> /dev/null || missing+=("$m"); done
if [ ${#missing[@]} -gt 0 ]; then
    if compgen -G "$wheels/*.whl" > /dev/null; then
        "$py" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
            --target "$site" "$wheels"/*.whl >> "$logs/setup.log" 2>&1
    else
        pins=(); for m in "${missing[@]}"; do pins+=("$(pin "$m")"); done
        "$py" -m pip install -q --no-deps --target "$site" "${pins[@]}" >> "$logs/setup.log" 2>&1
    fi
    for m in "${missing[@]}"; do
        "$py" -c "import $m" 2>> "$logs/setup.log" || fail "cannot import $m: put its wheel in \
$wheels (scripts/gpu-check.sh --fetch-wheels on a machine with PyPI) or give it network access"
    done
fi

part() {  # part NAME LIMIT_S COMMAND...: run under min(LIMIT, what is left of the budget)
    local name=$1 limit=$2
    shift 2
    local left=$((budget - ($(date +%s) - started)))
    [ "$left" -lt "$limit" ] && limit=$left
    if [ "$limit" -lt 10 ]; then
        echo "skipped: the budget of ${budget} s was spent" > "$logs/$name.log"
        return
    fi
    timeout --kill-after=10 "$limit" "$@" > "$logs/$name.log" 2>&1
    echo $? > "$logs/$name.rc"
}

if [ "$device" = cuda ]; then
    size=(); steps=(--steps 50); clips=()
else
    size=(--batch 2 --size 64x96 --width 0.125 --repeats 2 --warmup 1)
    steps=(--steps 5 --frames 20); clips=(--clips 8 --frames 12)
fi
part train 150 "$py" benchmarks/train_throughput.py --device "$device" --precisions fp32 bf16 \
    "${size[@]}"
part posegraph 60 "$py" -m pytest -q -p no:cacheprovider -k cuda tests/geometry
part agreement 120 "$py" benchmarks/device_agreement.py --devices cpu "$device" "${steps[@]}"
part data 60 "$py" benchmarks/data_throughput.py "${clips[@]}"
[ "$device" = cuda ] &&
    part compile 120 "$py" benchmarks/train_throughput.py --device cuda --parts compile --repeats 5

"$py" - "$logs" "$started" <<'EOF'
import json, re, subprocess, sys, time
from pathlib import Path

import torch

logs, started = Path(sys.argv[1]), int(sys.argv[2])
out = {
    "check": "geoloc-gpu",
    "card": torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none (CPU rehearsal)",
    "torch": torch.__version__,
    "cuda": torch.version.cuda,
    "geoloc_revision": subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip() or "unknown",
    "relocalizer_in_tree": Path("geoloc/localize").is_dir(),
}
problems = {}
parts = ("train", "posegraph", "agreement", "data", "compile")
for name in parts if torch.cuda.is_available() else parts[:-1]:
    log = logs / f"{name}.log"
    text = log.read_text() if log.is_file() else ""
    rc = (logs / f"{name}.rc").read_text().strip() if (logs / f"{name}.rc").is_file() else None
    if name == "posegraph":
        last = text.strip().splitlines()[-1] if text.strip() else ""
        counts = {k: int(n) for n, k in re.findall(r"(\d+) (passed|failed|skipped|deselected|error)", last)}
        out[name] = {"summary": last, **counts}
        if rc != "0" or counts.get("passed", 0) == 0 or counts.get("skipped", 0):
            problems[name] = f"exit {rc}: {last}"
        continue
    lines = [ln for ln in text.splitlines() if ln.startswith("{")]
    if rc == "0" and lines:
        result = json.loads(lines[-1])
        result.pop("benchmark", None)
        out[name] = result
    else:
        why = "timed out" if rc in ("124", "137") else f"exit {rc}"
        problems[name] = f"{why}: {' | '.join(text.strip().splitlines()[-3:])[:400]}"
out["problems"] = problems
out["logs"] = str(logs)
out["seconds"] = int(time.time()) - started
print(json.dumps(out))
sys.exit(1 if problems else 0)
EOF
