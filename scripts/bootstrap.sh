#!/usr/bin/env bash
# Set probscap up on a fresh Debian machine with Python >= 3.11, then run one job.
#
#   bash scripts/bootstrap.sh demo [ARGS...]   # set up, then `probscap demo ARGS`
#   bash scripts/bootstrap.sh test [ARGS...]   # set up, then the whole test suite (pytest ARGS)
#   bash scripts/bootstrap.sh setup            # set up only
#
# It installs the system library libusb-1.0-0 (Open3D needs it) only when it
# is missing, makes a virtual environment in .venv (PROBSCAP_VENV overrides),
# installs torch==2.13.0 (the CPU build where its wheel lies on disk;
# PROBSCAP_TORCH_INDEX may name a CPU wheel index elsewhere) and probscap with
# its test extras. A rerun with an unchanged pyproject.toml installs nothing.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${PROBSCAP_VENV:-$ROOT/.venv}"
JOB="${1:-setup}"
shift || true

say() { printf '[bootstrap] %s\n' "$*" >&2; }

find_python() {
    for cand in "${PYTHON:-}" python3.11 python3.12 python3.13 python3; do
        [ -n "$cand" ] || continue
        if command -v "$cand" >/dev/null 2>&1 &&
            "$cand" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' 2>/dev/null; then
            echo "$cand"
            return 0
        fi
    done
    say "no Python >= 3.11 found; install python3.11 (and python3.11-venv) or set PYTHON"
    return 1
}

have_libusb() {
    { ldconfig -p 2>/dev/null || /sbin/ldconfig -p 2>/dev/null || true; } | grep -q 'libusb-1.0.so.0'
}

APT_UPDATED=""
apt_install() {
    local sudo=""
    if [ "$(id -u)" != "0" ]; then sudo="sudo"; fi
    if ! command -v apt-get >/dev/null 2>&1; then
        say "apt-get not found: install $* with your system's package manager, then rerun"
        return 1
    fi
    if [ -z "$APT_UPDATED" ]; then
        $sudo apt-get update -qq
        APT_UPDATED=1
    fi
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "$@" >/dev/null
}

ensure_libusb() {
    if have_libusb; then return 0; fi
    say "installing libusb-1.0-0 (needed by open3d)"
    apt_install libusb-1.0-0
}

ensure_venv_module() {
    # Debian's python3.11 has no ensurepip until python3.11-venv is installed
    local py="$1" ver
    if "$py" -c 'import ensurepip, venv' >/dev/null 2>&1; then return 0; fi
    ver="$("$py" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')"
    say "installing python$ver-venv (the venv module of $py)"
    apt_install "python$ver-venv"
}

ensure_venv() {
    local py
    py="$(find_python)"
    if [ ! -x "$VENV/bin/python" ]; then
        ensure_venv_module "$py"
        say "creating virtual environment $VENV with $py"
        "$py" -m venv "$VENV"
    fi
    local want have
    want="$(cat "$ROOT/pyproject.toml" "$ROOT/scripts/bootstrap.sh" | sha256sum | cut -d' ' -f1)"
    have="$(cat "$VENV/.probscap-installed" 2>/dev/null || true)"
    if [ "$want" = "$have" ]; then return 0; fi
    say "installing Python packages (a few minutes the first time)"
    "$VENV/bin/python" -m pip install -q --upgrade pip
    if [ -n "${PROBSCAP_TORCH_INDEX:-}" ]; then
        "$VENV/bin/python" -m pip install -q "torch==2.13.0" --index-url "$PROBSCAP_TORCH_INDEX"
    else
        "$VENV/bin/python" -m pip install -q "torch==2.13.0"
    fi
    "$VENV/bin/python" -m pip install -q -e "$ROOT[test]"
    echo "$want" >"$VENV/.probscap-installed"
}

ensure_libusb
ensure_venv
export MPLBACKEND="${MPLBACKEND:-Agg}"
cd "$ROOT"
case "$JOB" in
    setup) say "ready: $VENV/bin/probscap" ;;
    demo) exec "$VENV/bin/probscap" demo "$@" ;;
    test) exec "$VENV/bin/python" -m pytest "$@" ;;
    *) say "unknown job '$JOB'; use demo, test or setup"; exit 2 ;;
esac
