#!/usr/bin/env bash
# scripts/setup.sh: make this checkout ready to run and test, from any cwd.
#
#   1. find CPython 3.11 (bpy 5.0.1 exists only for 3.11);
#   2. check the Debian libraries bpy/EGL need and the C build tools; install them
#      with apt-get when running as root, else print the exact apt-get line and fail;
#   3. create the venv (default .venv; SHGRAD_VENV overrides, relative to the repo root) and install
#      requirements.txt, only when that file changed since the last install;
#   4. build and install the native wheel (shgrad_native) when anything under
#      native/ (or requirements.txt) changed since the last build.
#
# Idempotent: when nothing changed it does only the checks and prints one line.
# Stamps (sha256) live inside the venv: .shgrad-requirements.sha256, .shgrad-native.sha256.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

VENV="${SHGRAD_VENV:-.venv}"
REQ="requirements.txt"
WHEEL_DIR="build/wheels"
T0=$SECONDS

say() { printf 'setup: %s\n' "$*"; }
die() { printf 'setup: error: %s\n' "$*" >&2; exit 1; }

# Serialise concurrent runs in one checkout (two pip installs into one venv corrupt it).
mkdir -p build
if command -v flock >/dev/null 2>&1; then
    exec 9>build/.setup.lock
    flock 9
fi

# ---------------------------------------------------------------- 1. Python 3.11
# Prints "VERSION\nINCLUDE_DIR" for a working 3.11 interpreter, fails otherwise.
py_probe() {
    "$1" -c 'import sys, sysconfig
if sys.version_info[:2] != (3, 11): sys.exit(1)
print("%d.%d.%d" % sys.version_info[:3]); print(sysconfig.get_paths()["include"])' 2>/dev/null
}

PY="" PROBE=""
# An existing venv's interpreter is a 3.11 already (and skips slow pyenv shims).
for cand in "$VENV/bin/python" python3.11 python3; do
    if [[ "$cand" == */* ]]; then [[ -x "$cand" ]] || continue
    else command -v "$cand" >/dev/null 2>&1 || continue; fi
    if PROBE="$(py_probe "$cand")"; then PY="$cand"; break; fi
done
[[ -n "$PY" ]] || die "Python 3.11 not found (bpy 5.0.1 needs CPython 3.11). On Debian 12 its python3 is 3.11: apt-get install -y python3 python3-venv python3-dev; elsewhere: pyenv install 3.11 and put python3.11 on PATH."
PY_VERSION="${PROBE%%$'\n'*}"
PY_INCLUDE="${PROBE#*$'\n'}"

# ---------------------------------------------------------------- 2. system deps
# Shared library (as ldconfig names it) -> Debian 12 package that provides it.
# libGL/libEGL: Workbench/EEVEE, the gpu module and moderngl's EGL context (Mesa llvmpipe).
declare -A LIB_PKG=(
    [libX11.so.6]=libx11-6 [libXrender.so.1]=libxrender1 [libXfixes.so.3]=libxfixes3
    [libXi.so.6]=libxi6 [libxkbcommon.so.0]=libxkbcommon0 [libSM.so.6]=libsm6
    [libXext.so.6]=libxext6 [libGL.so.1]=libgl1 [libEGL.so.1]=libegl1
)
LIB_ORDER=(libX11.so.6 libXrender.so.1 libXfixes.so.3 libXi.so.6 libxkbcommon.so.0
           libSM.so.6 libXext.so.6 libGL.so.1 libEGL.so.1)

missing_pkgs() {  # prints the Debian packages still needed, space-separated
    local ldc pkgs=() libs
    ldc="$(command -v ldconfig || echo /sbin/ldconfig)"
    # "\tlibX11.so.6 (libc6,x86-64) => /lib/..." -> "libX11.so.6"; only 64-bit x86 entries.
    libs="$("$ldc" -p 2>/dev/null | awk '/x86-64/ {print $1}')" || libs=""
    local lib
    for lib in "${LIB_ORDER[@]}"; do
        grep -qxF "$lib" <<<"$libs" || pkgs+=("${LIB_PKG[$lib]}")
    done
    command -v gcc >/dev/null 2>&1 || pkgs+=(gcc)
    # Python.h for the interpreter the venv uses (a pyenv Python ships its own headers).
    [[ -f "$PY_INCLUDE/Python.h" ]] || pkgs+=(python3-dev)
    # venv creation needs ensurepip (Debian splits it into python3-venv).
    if [[ ! -x "$VENV/bin/python" ]] && ! "$PY" -c 'import ensurepip' 2>/dev/null; then
        pkgs+=(python3-venv)
    fi
    echo "${pkgs[*]}"
}

MISSING="$(missing_pkgs)"
if [[ -n "$MISSING" ]]; then
    APT_LINE="apt-get update && apt-get install -y $MISSING"
    if [[ "$(id -u)" == 0 ]] && command -v apt-get >/dev/null 2>&1; then
        say "missing system packages: $MISSING; installing"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -q >/dev/null
        # shellcheck disable=SC2086  # word splitting of the package list is intended
        apt-get install -y -q $MISSING >/dev/null
        MISSING="$(missing_pkgs)"
        [[ -z "$MISSING" ]] || die "still missing after apt-get install: $MISSING"
    else
        die "missing system packages: $MISSING. Install them as root (Debian 12): sudo sh -c '$APT_LINE'"
    fi
fi

# ---------------------------------------------------------------- 3. venv + requirements
DID=()
VPY="$VENV/bin/python"
if ! [[ -x "$VPY" ]] || ! py_probe "$VPY" >/dev/null; then
    if [[ -e "$VENV" && ! -f "$VENV/pyvenv.cfg" ]]; then
        die "$VENV exists but is not a virtual environment; move it away or set SHGRAD_VENV"
    fi
    say "creating venv $VENV with $PY ($PY_VERSION)"
    rm -rf "$VENV"
    "$PY" -m venv "$VENV"
    DID+=("created $VENV")
fi

REQ_HASH="$(sha256sum "$REQ" | cut -d' ' -f1)"
REQ_STAMP="$VENV/.shgrad-requirements.sha256"
if [[ "$(cat "$REQ_STAMP" 2>/dev/null || true)" != "$REQ_HASH" ]]; then
    say "installing $REQ into $VENV"
    "$VPY" -m pip install -q --disable-pip-version-check -r "$REQ"
    echo "$REQ_HASH" >"$REQ_STAMP"
    DID+=("installed requirements")
fi

# ---------------------------------------------------------------- 4. native wheel
native_hash() {  # sources under native/ (not build outputs) plus the toolchain pins
    {
        find native \( -name build -o -name dist -o -name '*.egg-info' -o -name __pycache__ \) -prune \
            -o -type f ! -name '*.so' ! -name '*.o' ! -name '*.pyc' -print0 \
            | LC_ALL=C sort -z | xargs -0 -r sha256sum
        echo "$REQ_HASH $PY_VERSION"
    } | sha256sum | cut -d' ' -f1
}

if [[ ! -d native ]]; then
    NATIVE_STATE="skipped: native/ does not exist yet"
elif [[ ! -f native/pyproject.toml && ! -f native/setup.py ]]; then
    NATIVE_STATE="skipped: native/ has no pyproject.toml or setup.py yet"
else
    NATIVE_STAMP="$VENV/.shgrad-native.sha256"
    NATIVE_HASH="$(native_hash)"
    installed=("$VENV"/lib/python3.11/site-packages/shgrad_native-*.dist-info)
    if [[ "$(cat "$NATIVE_STAMP" 2>/dev/null || true)" != "$NATIVE_HASH" || ! -e "${installed[0]}" ]]; then
        say "building native/ (shgrad_native wheel)"
        mkdir -p "$WHEEL_DIR"
        rm -f "$WHEEL_DIR"/shgrad_native-*.whl
        "$VPY" -m pip wheel -q --disable-pip-version-check --no-build-isolation --no-deps ./native -w "$WHEEL_DIR"
        wheels=("$WHEEL_DIR"/shgrad_native-*.whl)
        [[ -e "${wheels[0]}" && ${#wheels[@]} -eq 1 ]] || die "expected one shgrad_native wheel in $WHEEL_DIR, found: ${wheels[*]}"
        "$VPY" -m pip install -q --disable-pip-version-check --force-reinstall --no-deps "${wheels[0]}"
        native_hash >"$NATIVE_STAMP"   # after the build: in-tree build outputs are excluded anyway
        DID+=("built $(basename "${wheels[0]}")")
        NATIVE_STATE="installed"
    else
        NATIVE_STATE="up to date"
    fi
fi

# ---------------------------------------------------------------- 5. summary
if ((${#DID[@]})); then
    CHANGES="$(IFS=';'; echo "${DID[*]}" | sed 's/;/; /g')"
else
    CHANGES="nothing to do"
fi
say "ready in $((SECONDS - T0))s: Python $PY_VERSION, venv $VENV, shgrad_native $NATIVE_STATE; $CHANGES"
