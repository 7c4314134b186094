#!/usr/bin/env bash
# The wheel as a user gets it: build it, check that its only top-level import name is estac,
# install it into a fresh virtual environment outside the checkout, and run a short simulated
# trial and a benchmark from another working directory. CI runs this after the set-up.
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

.venv/bin/python -m pip wheel -q --no-deps --wheel-dir "$work/dist" .
wheel=$(ls "$work"/dist/estac-*.whl)
.venv/bin/python - "$wheel" <<'PY'
import sys, zipfile
names = {name.split("/")[0] for name in zipfile.ZipFile(sys.argv[1]).namelist()}
top = {name for name in names if not name.endswith(".dist-info")}
if top != {"estac"}:
    sys.exit(f"check_wheel: the wheel installs {sorted(top)}, not estac alone")
PY

python3.11 -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q -c scripts/constraints.txt "$wheel"  # measured versions
cd "$work"  # nowhere near the checkout
export MUJOCO_GL=egl
"$work/venv/bin/python" -c "import estac.control, estac.pipeline.run, estac.core.frames"
for name in control tactile perception models pipeline core; do
    if "$work/venv/bin/python" -c "import $name" 2>/dev/null; then
        echo "check_wheel: 'import $name' works outside the checkout" >&2
        exit 1
    fi
done
# a short trial: 20 simulated seconds are too few to insert L4 (exit 1), enough to wiggle
status=0
"$work/venv/bin/estac-pipeline" --object L4 --init aligned --max-time-s 20 --json \
    > trial.json || status=$?
if [ "$status" -gt 1 ]; then
    echo "check_wheel: estac-pipeline failed (exit $status)" >&2
    exit 1
fi
"$work/venv/bin/python" -c "import json; r = json.load(open('trial.json')); \
assert r['stop_reason'] in ('success', 'timeout') and r['max_strain_px'] >= 0, r"
"$work/venv/bin/estac-bench" esc --steps 2000 --repeats 1
echo "check_wheel: the wheel installs estac alone and runs from $work"
