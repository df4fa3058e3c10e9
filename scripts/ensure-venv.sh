#!/usr/bin/env bash
# Create or refresh .venv at the repository root with the pinned dependencies.
# It reinstalls only when pyproject.toml or the constraints file changed since the last install.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.venv"
constraints="$root/requirements/constraints.txt"
stamp="$venv/.geoloc-install-stamp"
python=${PYTHON:-python3}

want=$(cat "$root/pyproject.toml" "$constraints" | sha256sum | cut -d' ' -f1)
if [ ! -x "$venv/bin/python" ]; then
    echo "ensure-venv: creating $venv with $($python --version)"
    "$python" -m venv "$venv"
fi
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    echo "ensure-venv: installing pinned dependencies (a few minutes on a fresh machine)"
    log="$venv/install.log"
    if ! "$venv/bin/python" -m pip install --disable-pip-version-check \
        -c "$constraints" -e "$root[test]" > "$log" 2>&1; then
        grep -v "^WARNING: Location" "$log" | tail -n 40
        echo "ensure-venv: pip install failed; full log in $log" >&2
        exit 1
    fi
    echo "$want" > "$stamp"
fi
