#!/usr/bin/env bash
# Set up bayescal in ./.venv with a Python >= 3.12 (found on PATH or under pyenv).
# Idempotent: re-installs only when pyproject.toml changed since the last run.
set -euo pipefail
cd "$(dirname "$0")/.."

ok() { "$1" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null; }

find_python() {
    local c
    for c in "${BAYESCAL_PYTHON:-}" python3.13 python3.12 python3; do
        [[ -n "$c" ]] && command -v "$c" >/dev/null 2>&1 && ok "$(command -v "$c")" && { command -v "$c"; return; }
    done
    local root
    root=$( (pyenv root 2>/dev/null) || echo "$HOME/.pyenv")
    for c in $(ls -d "$root"/versions/3.1[2-9]*/bin/python 2>/dev/null | sort -rV); do
        ok "$c" && { echo "$c"; return; }
    done
    for c in /usr/local/bin/python3.1[2-9] /usr/bin/python3.1[2-9]; do
        [[ -x "$c" ]] && ok "$c" && { echo "$c"; return; }
    done
    return 1
}

stamp=.venv/.bayescal-installed
want=$(cat pyproject.toml | sha256sum | cut -c1-16)
if [[ -x .venv/bin/python ]] && ok .venv/bin/python && [[ -f $stamp ]] && [[ $(cat $stamp) == "$want" ]]; then
    exit 0
fi
py=$(find_python) || { echo "bootstrap: no Python >= 3.12 found (set BAYESCAL_PYTHON=/path/to/python3.12)" >&2; exit 2; }
echo "bootstrap: using $py ($("$py" --version))" >&2
[[ -x .venv/bin/python ]] && ok .venv/bin/python || { rm -rf .venv; "$py" -m venv .venv; }
.venv/bin/python -m pip install -q --disable-pip-version-check -e ".[test]" 2> >(grep -v "^WARNING: Location" >&2)
echo "$want" > $stamp
