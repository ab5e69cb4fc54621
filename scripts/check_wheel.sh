#!/usr/bin/env bash
# The wheel a user installs: build wheel and sdist, twine check them, check the package data
# ships, install the wheel (not editable) into an empty venv beside the CPU torch and the
# exact tested set, then run the CLI and import every extra from outside the source tree.
# Usage: scripts/check_wheel.sh [PYTHON]   (make wheel-check; .ci/run calls it)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${1:-.venv/bin/python}
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
"$PY" -m build --wheel --sdist --outdir "$WORK/dist" . > "$WORK/build.log" 2>&1 \
    || { tail -20 "$WORK/build.log"; exit 1; }
"$PY" -m twine check --strict "$WORK"/dist/*
WHEEL=$(ls "$WORK"/dist/*.whl)
for member in r3m/py.typed r3m/presets/paper_reward.yaml r3m/presets/paper-robotics.yaml \
    r3m/presets/paper-chosen.yaml r3m/presets/reduced.yaml r3m/presets/lam-e2e.yaml \
    r3m/presets/lm-sentiment.yaml r3m/presets/lm-two-samples.yaml; do
    "$PY" -c "import sys, zipfile; sys.exit(sys.argv[2] not in zipfile.ZipFile(sys.argv[1]).namelist())" \
        "$WHEEL" "$member" || { echo "wheel lacks $member"; exit 1; }
done
python3 -m venv "$WORK/venv"
"$WORK/venv/bin/pip" install -q "torch==2.13.0"
"$WORK/venv/bin/pip" install -q -c constraints.txt "${WHEEL}[control,sweep,text,wandb,audit]"
cd "$WORK"  # away from src/: the installed wheel, not the tree, is what runs
venv/bin/r3m --version
venv/bin/r3m --help > /dev/null
venv/bin/r3m bandit --quick --no-progress --out "$WORK/bandit" > /dev/null
test -s "$WORK/bandit/results.json"
venv/bin/r3m sweep reduced --dry-run --out "$WORK/sweep" > /dev/null  # presets found in the wheel
venv/bin/python -c "
import r3m, r3m.losses, r3m.noise, r3m.data, r3m.stats, r3m.checkpoint
import r3m.control.loop, r3m.control.envs      # control extra
import r3m.sweep.runner, ray                   # sweep extra
import r3m.lm.dpo, r3m.lm.reward, r3m.lm.baselines  # text extra
import r3m.tracking, wandb                     # wandb extra
import r3m.audit.core, cleanlab.filter         # audit extra
assert 'site-packages' in r3m.__file__, r3m.__file__
print('wheel', r3m.__version__, 'installs and runs from', r3m.__file__)
"
