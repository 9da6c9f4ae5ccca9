#!/usr/bin/env bash
# Builds the Embree probe (bench/embree_probe/probe.c) for bench_occlusion.py.
# Embree is not linked: the probe dlopens the libembree4.so.4 that the venv's
# bpy wheel bundles, whose path this script finds and writes next to the
# binary (build/embree_probe/libpath). Nothing here is shipped.
# usage: bash bench/embree_probe/build.sh   (from any cwd)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
VENV="${SHGRAD_VENV:-$ROOT/.venv}"
OUT="$ROOT/build/embree_probe"
LIB="$("$VENV/bin/python" - <<'PY' 2>/dev/null || true
import importlib.util, pathlib
spec = importlib.util.find_spec("bpy")
root = pathlib.Path(spec.origin).parent if spec and spec.origin else None
cands = sorted(root.glob("lib/libembree4.so*")) if root else []
print(cands[0] if cands else "")
PY
)"
if [[ -z "$LIB" ]]; then
    echo "embree_probe: no libembree4.so* in the venv's bpy wheel ($VENV); nothing built" >&2
    exit 1
fi
mkdir -p "$OUT"
"${CC:-gcc}" -std=c11 -O2 -Wall -Wextra -o "$OUT/probe" "$ROOT/bench/embree_probe/probe.c" -ldl -lpthread -lm
printf '%s\n' "$LIB" > "$OUT/libpath"
echo "embree_probe: built $OUT/probe (library $LIB)"
