#!/usr/bin/env bash
# Cross-compile the float build for a Cortex-M4 (Debian's gcc-arm-none-eabi), its MLP weights
# stored as IEEE half patterns (WEIGHTS=half; WEIGHTS=real for float arrays), print code and
# data sizes, and run the example on QEMU's mps2-an386 board (Cortex-M4 with FPU) through
# semihosting. Needs: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm
#   [WEIGHTS=real] bash codegen/harness/cortex-m4/run.sh [BUILD_DIR [GENERATED_DIR]]
# GENERATED_DIR: another generated library (python -m codegen --models DIR --out GENERATED_DIR);
# default generated/. A set whose MLP weights are not half values needs WEIGHTS=real.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out=${1:-$(mktemp -d)}
gen=$(cd "${2:-$here/../../../generated}" && pwd)
weights=${WEIGHTS:-half}
flags="-Os -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard"
make -s -C "$gen" PRECISION=float WEIGHTS="$weights" CC=arm-none-eabi-gcc AR=arm-none-eabi-ar \
  CFLAGS="$flags" BUILD="$out/lib" lib
echo "object            code  rodata (bytes; -Os, float, $weights weights)"
for o in "$out"/lib/*.o; do
  arm-none-eabi-size -A "$o" | awk -v f="$(basename "$o")" \
    '/^\.text/{t+=$2} /^\.rodata/{r+=$2} END{printf "%-16s %6d  %6d\n", f, t, r}'
done
if arm-none-eabi-nm "$out"/lib/*.o | grep -q "__aeabi_d"; then
  echo "double-precision soft-float calls in the float build" >&2; exit 1
fi
# shellcheck disable=SC2086
arm-none-eabi-gcc -std=c99 -DTRACE_FLOAT $flags -I"$gen/include" "$here/startup.c" \
  "$gen/examples/main.c" "$out/lib/libtrace.a" -lm --specs=rdimon.specs -T "$here/mps2.ld" \
  -o "$out/example.elf"
arm-none-eabi-size "$out/example.elf"
if command -v qemu-system-arm > /dev/null; then
  timeout 60 qemu-system-arm -M mps2-an386 -nographic -semihosting -kernel "$out/example.elf"
fi
