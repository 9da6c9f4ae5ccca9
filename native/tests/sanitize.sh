#!/usr/bin/env bash
# Builds the C kernel (every ISA file with its own flags) together with
# fuzz_api.c under AddressSanitizer + UndefinedBehaviorSanitizer and runs it.
# usage: bash native/tests/sanitize.sh [iterations]
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
NATIVE="$HERE/.."
OUT="$(mktemp -d)"
trap 'rm -rf "$OUT"' EXIT
CC="${CC:-gcc}"
FLAGS=(-std=c11 -O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all
       -DSHG_HAVE_X86_KERNELS -I"$NATIVE/include" -I"$NATIVE/src")
objs=()
for src in shgrad lobes cpu threadpool_pthread isa_scalar bvh trace; do
    "$CC" "${FLAGS[@]}" -march=x86-64-v2 -c "$NATIVE/src/$src.c" -o "$OUT/$src.o"; objs+=("$OUT/$src.o")
done
"$CC" "${FLAGS[@]}" -march=x86-64-v2 -mavx2 -mfma -c "$NATIVE/src/isa_avx2.c" -o "$OUT/isa_avx2.o"
"$CC" "${FLAGS[@]}" -march=x86-64-v2 -mavx2 -mfma -mavx512f -c "$NATIVE/src/isa_avx512.c" -o "$OUT/isa_avx512.o"
"$CC" "${FLAGS[@]}" -march=x86-64-v2 -mavx2 -mfma -c "$NATIVE/src/trace_avx2.c" -o "$OUT/trace_avx2.o"
"$CC" "${FLAGS[@]}" "$HERE/fuzz_api.c" "${objs[@]}" "$OUT/isa_avx2.o" "$OUT/isa_avx512.o" "$OUT/trace_avx2.o" -o "$OUT/fuzz_api" -lm -lpthread
ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1 "$OUT/fuzz_api" "${1:-2000}"
