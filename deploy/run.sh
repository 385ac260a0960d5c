#!/usr/bin/env bash
# depthpose: set-up and entry point (see README.md, "Quick start").
#
#   bash deploy/run.sh up [ARGS...]     start the system        (depthpose up ARGS...)
#   bash deploy/run.sh test [ARGS...]   run the test suite      (python -m pytest ARGS..., default -q)
#   bash deploy/run.sh lint             ruff (lint + format), the import layers, mypy
#   bash deploy/run.sh ARGS...          any other depthpose command, e.g. `data check`
#
# On every call: create .venv in the repository with python3 -m venv if it is missing or
# broken, and install the project into it (pip install -e '.[test,lint]') when pyproject.toml
# changed since the last install (a stamp file in .venv records it). Works from any
# current directory. PYTHON=/path/to/python3.x picks the interpreter.
set -euo pipefail

die() { echo "deploy/run.sh: $*" >&2; exit 1; }

REPO=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/.." && pwd)
cd -- "$REPO"

PYTHON=${PYTHON:-python3}
VENV=$REPO/.venv
STAMP=$VENV/.depthpose-install-stamp
MIN_PYTHON=3.11   # as requires-python in pyproject.toml

python_ok() {  # true when "$1" runs and is at least MIN_PYTHON
    "$1" -c "import sys; sys.exit(0 if sys.version_info >= tuple(map(int, '$MIN_PYTHON'.split('.'))) else 1)" 2>/dev/null
}

ensure_venv() {
    if [[ -x $VENV/bin/python ]] && python_ok "$VENV/bin/python"; then
        return
    fi
    command -v "$PYTHON" >/dev/null 2>&1 \
        || die "$PYTHON not found: install Python >= $MIN_PYTHON (or set PYTHON=/path/to/python3)"
    if ! python_ok "$PYTHON"; then
        die "Python >= $MIN_PYTHON is needed, $PYTHON is $("$PYTHON" -c 'import platform; print(platform.python_version())' 2>&1)"
    fi
    if [[ -e $VENV ]]; then
        echo "deploy/run.sh: $VENV is broken or too old; recreating it" >&2
        rm -rf -- "$VENV"
    fi
    echo "deploy/run.sh: creating $VENV with $("$PYTHON" -c 'import sys; print(sys.executable)')" >&2
    "$PYTHON" -m venv "$VENV" \
        || die "python3 -m venv failed; on Debian/Ubuntu install python3-venv (apt-get install python3-venv)"
}

ensure_installed() {
    # The stamp holds the digest of pyproject.toml and the interpreter it was installed with.
    local want
    want="$("$VENV/bin/python" -c 'import hashlib, sys; print(hashlib.sha256(open("pyproject.toml", "rb").read()).hexdigest(), sys.version.split()[0])')"
    if [[ -f $STAMP && "$(cat -- "$STAMP")" == "$want" ]]; then
        return
    fi
    echo "deploy/run.sh: installing depthpose and its dependencies into .venv (pyproject.toml changed)" >&2
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -e '.[test,lint]' \
        || die "pip install -e '.[test,lint]' failed (see the messages above; is the package index reachable?)"
    printf '%s\n' "$want" > "$STAMP"
}

run_lint() {
    # Every check runs and reports; the exit status is 1 when any failed.
    local failed=0
    echo "deploy/run.sh lint: ruff check" >&2
    "$VENV/bin/ruff" check . || failed=1
    echo "deploy/run.sh lint: ruff format --check" >&2
    "$VENV/bin/ruff" format --check . || failed=1
    # import-linter (grimp) finds a package's modules in its folder; installed, depthpose.services
    # is a folder inside depthpose, in the checkout it is not: check a copy laid out as installed.
    echo "deploy/run.sh lint: lint-imports (the layers)" >&2
    local tree
    tree=$(mktemp -d)
    cp -r shared/depthpose "$tree/depthpose"
    cp -r services/depthpose/services "$tree/depthpose/services"
    (cd "$tree" && PYTHONPATH="$tree" "$VENV/bin/lint-imports" "$REPO/pyproject.toml") || failed=1
    rm -rf -- "$tree"
    echo "deploy/run.sh lint: mypy" >&2
    "$VENV/bin/mypy" || failed=1
    return "$failed"
}

ensure_venv
ensure_installed

case "${1-}" in
    up)
        shift
        exec "$VENV/bin/depthpose" up "$@"
        ;;
    test)
        shift
        if [[ $# -eq 0 ]]; then
            set -- -q
        fi
        exec "$VENV/bin/python" -m pytest "$@"
        ;;
    lint)
        shift
        run_lint
        ;;
    "")
        sed -n '2,12s/^# \{0,1\}//p' "${BASH_SOURCE[0]}"
        exit 2
        ;;
    *)
        exec "$VENV/bin/depthpose" "$@"
        ;;
esac
