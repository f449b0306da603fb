#!/usr/bin/env bash
# Runs every test: the Rust unit and integration tests, then the pymavlink suite against the
# release binaries. Needs only Rust and Python 3.11; the Python packages come from
# tests/python/requirements.txt into .venv, and Kestrel's own (kestrel_tools, pyproject.toml)
# is installed there editable.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo test (release: the same binaries the Python suite drives)"
# every Rust test bounds its own waits; this bound is the last resort (libtest has no timeout)
cargo build --release --workspace --all-targets
status=0
timeout --kill-after=10 900 cargo test --release --workspace || status=$?
if [[ $status -eq 124 ]]; then
    echo "cargo test ran past 15 minutes: a test hangs (the last 'Running' line above names it)" >&2
fi
[[ $status -eq 0 ]] || exit $status

echo "== Python suite"
# reinstalled when either requirements file or pyproject.toml changed (the venv keeps a copy of
# all three); pip runs as `python -m pip`, so a venv copied from another folder (whose pip script
# names the old path) installs into this one. The package (kestrel_tools, python/) goes in
# editable, without its dependencies: each is pinned in requirements.txt, installed just before
# (tests/python/test_package.py checks that every one is).
requirements=$(cat tests/python/requirements.txt tests/python/requirements-nodeps.txt pyproject.toml)
if [[ ! -x .venv/bin/python ]] || [[ "$(cat .venv/requirements.txt 2>/dev/null)" != "$requirements" ]]; then
    python3 -m venv --clear .venv  # afresh: nothing left over from an older list
    .venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt
    .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps -r tests/python/requirements-nodeps.txt
    .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps -e .
    printf '%s\n' "$requirements" > .venv/requirements.txt
fi
# the editable install names one checkout's python/: a venv copied from another checkout would
# import that one's package, so it is pointed at this one
if ! .venv/bin/python -c 'import pathlib, sys, kestrel_tools
sys.exit(pathlib.Path(kestrel_tools.__path__[0]).resolve() != pathlib.Path("python/kestrel_tools").resolve())' 2>/dev/null; then
    .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps -e .
fi
# each run in a temporary folder of its own (two runs side by side share no path), removed when
# all passed; the failed tests' folders (logs, truth logs) are kept and named. Every test has a
# timeout (tests/python/pytest.ini); extra arguments go to pytest.
basetemp=$(mktemp -d "${TMPDIR:-/tmp}/kestrel-pytest.XXXXXX")
status=0
KESTREL_BIN_DIR="$PWD/target/release" .venv/bin/python -m pytest tests/python -q --basetemp="$basetemp" "$@" || status=$?
if [[ $status -eq 0 ]]; then
    rm -rf "$basetemp"
else
    echo "the failed tests' logs are in $basetemp" >&2
fi
exit $status
