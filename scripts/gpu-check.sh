#!/usr/bin/env bash
# The GPU check: on any Vulkan device (an NVIDIA H100 lent for minutes, or lavapipe here), with nothing but the
# kit that scripts/gpu-kit.sh built (no network, no Rust toolchain needed). It prints
#   1. the device, the driver and the Vulkan ICD (driver manifest) the loader used;
#   2. the golden parity tests of avdc-train (UNet forward, train step, DDIM, EMA, Adam) on that device;
#   3. for each preset: a training step at batch 1 and at the largest of BIG_BATCHES that runs, and DDIM-10 at
#      batch 1, as seconds, samples/s, the time per UNet forward, and peak GPU memory (nvidia-smi, where there).
# Every part is time-boxed so the whole check ends within BUDGET seconds. Exit 0 when the golden tests passed
# and every row ran, 1 otherwise (a row that failed or ran out of time says so).
#
#   scripts/gpu-check.sh                          # the full check, on the first Vulkan device
#   PRESETS=tiny-cpu BIG_BATCHES="2" scripts/gpu-check.sh   # a quick one (lavapipe)
#
# Environment: KIT (default gpu-kit), DEVICE (default vulkan; vulkan:N for the N-th discrete GPU), PRESETS
# (default "tiny-cpu metaworld bridge"), BIG_BATCHES (tried largest first, default "32 16 8"), BUDGET (default
# 720 s), STEPS (timed training steps per bench, default 3).
set -uo pipefail
cd "$(dirname "$0")/.."
KIT="${KIT:-gpu-kit}"
DEVICE="${DEVICE:-vulkan}"
PRESETS="${PRESETS:-tiny-cpu metaworld bridge}"
BIG_BATCHES="${BIG_BATCHES:-32 16 8}"
BUDGET="${BUDGET:-720}"
STEPS="${STEPS:-3}"
start=$(date +%s)
left() { echo $((BUDGET - ($(date +%s) - start))); }
say() { printf '\n=== %s (%ss left)\n' "$1" "$(left)"; }
[ -f "$KIT/avdc-train.gz" ] && [ -f "$KIT/avdc-train-it.gz" ] || {
  echo "no kit in $KIT: build it with scripts/gpu-kit.sh first" >&2
  exit 1
}
work="$(mktemp -d)"
for name in avdc-train avdc-train-it; do
  gzip -dc "$KIT/$name.gz" >"$work/$name" && chmod +x "$work/$name"
done
bin="$work"

say "Vulkan loader, driver and ICD"
if ! ldconfig -p 2>/dev/null | grep -q 'libvulkan\.so\.1'; then
  deb="$(ls "$KIT"/libvulkan1_*.deb 2>/dev/null | head -n 1)"
  if [ -n "$deb" ]; then
    dpkg-deb -x "$deb" "$work/loader"
    export LD_LIBRARY_PATH="$(dirname "$(find "$work/loader" -name 'libvulkan.so.1' | head -n 1)")${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
    echo "no system Vulkan loader: using $(basename "$deb") from the kit"
  else
    echo "no system Vulkan loader and none in the kit"
  fi
fi
icds="$(ls /usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json 2>/dev/null)"
if [ -z "${VK_ICD_FILENAMES:-}" ] && ! printf '%s' "$icds" | grep -qi nvidia && command -v nvidia-smi >/dev/null; then
  # A container often has NVIDIA's driver libraries but not its ICD manifest; the library is the ICD.
  lib="$(ldconfig -p | grep -o '/[^ ]*libGLX_nvidia\.so\.0' | head -n 1)"
  if [ -n "$lib" ]; then
    printf '{"file_format_version": "1.0.0", "ICD": {"library_path": "%s", "api_version": "1.3"}}\n' "$lib" \
      >"$work/nvidia_icd.json"
    export VK_ICD_FILENAMES="$work/nvidia_icd.json"
    echo "wrote an ICD manifest for $lib"
  fi
fi
echo "ICD manifests: $(printf '%s' "${VK_ICD_FILENAMES:-${icds:-none found}}" | tr '\n' ' ')"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
command -v vulkaninfo >/dev/null && vulkaninfo --summary 2>/dev/null | grep -E 'deviceName|driverName|driverInfo|apiVersion'
echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores"

say "golden parity tests on $DEVICE"
# The test binary finds testdata/ from CARGO_MANIFEST_DIR, which cargo would have set.
AVDC_TEST_DEVICE="$DEVICE" CARGO_MANIFEST_DIR="$PWD/train" timeout "$(($(left) / 3))" \
  "$bin/avdc-train-it" golden_unet golden_diffusion golden_ema --test-threads 1 2>&1 | tail -n 25
golden=${PIPESTATUS[0]}
echo "golden tests: exit $golden"

# The most GPU memory used while a command runs (MiB, nvidia-smi's figure), or "-" without nvidia-smi.
peak_mem() {
  if ! command -v nvidia-smi >/dev/null; then
    "$@"
    local rc=$?
    echo "-" >"$work/mem"
    return $rc
  fi
  nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits -lms 200 >"$work/mem.log" 2>/dev/null &
  local poll=$!
  "$@"
  local rc=$?
  kill "$poll" 2>/dev/null
  wait "$poll" 2>/dev/null
  sort -n "$work/mem.log" | tail -n 1 >"$work/mem"
  return $rc
}
field() { grep -o "\"$1\": *[0-9.eE+-]*" "$2" | head -n 1 | sed 's/.*: *//'; }

# One bench run: preset, train batch, sample batch, DDIM steps; prints a table row, fails if the run did.
bench() {
  local preset="$1" batch="$2" sbatch="$3" ssteps="$4" limit
  limit=$(($(left) - 5))
  [ "$limit" -gt 20 ] || { echo "$preset batch $batch: out of time"; return 1; }
  peak_mem timeout "$limit" "$bin/avdc-train" bench --config "configs/$preset.toml" --device "$DEVICE" \
    --threads "$(nproc)" --batch "$batch" --sample-batch "$sbatch" --steps "$STEPS" --sample-steps "$ssteps" \
    >"$work/bench.json" 2>"$work/bench.err"
  local rc=$?
  if [ $rc -eq 124 ]; then
    echo "$preset batch $batch: stopped by the time box after ${limit} s"
    return 1
  elif [ $rc -ne 0 ]; then
    echo "$preset batch $batch: failed (exit $rc): $(grep -v '^device ' "$work/bench.err" | tail -n 2 | tr '\n' ' ')"
    return 1
  fi
  local step sample alloc
  step=$(field train_step_median_s "$work/bench.json")
  sample=$(field sample_s "$work/bench.json")
  alloc=$(field device_memory_mb "$work/bench.json")
  [ -n "$step" ] && [ -n "$sample" ] || { echo "$preset batch $batch: no timings in the bench's JSON"; return 1; }
  awk -v p="$preset" -v b="$batch" -v s="$step" -v sb="$sbatch" -v ss="$ssteps" -v d="$sample" \
    -v m="$(cat "$work/mem")" -v a="${alloc:--}" 'BEGIN {
      al = (a == "-" ? "-" : sprintf("%.0f", a))
      printf "%-10s %5d %12.4f %10.2f %8s %10.3f %12.4f %9s %9s\n", p, b, s, b / s,
        sb "x" ss, d, d / ss, m, al }'
}

say "benchmarks on $DEVICE"
printf '%-10s %5s %12s %10s %8s %10s %12s %9s %9s\n' preset batch "step s" samples/s "DDIM bxS" "DDIM s" \
  "s/forward" "GPU MiB" "alloc MiB"
first=1 failed=0
for preset in $PRESETS; do
  bench "$preset" 1 1 10 || failed=$((failed + 1))
  if [ $first = 1 ]; then grep -m1 '^device ' "$work/bench.err"; first=0; fi
  big=0
  for b in $BIG_BATCHES; do
    bench "$preset" "$b" 1 1 && { big=1; break; }
  done
  [ $big = 1 ] || failed=$((failed + 1))
done
echo "(step s: median training step; DDIM bxS: sample batch x DDIM steps; s/forward: DDIM s / steps, one UNet"
echo " forward at guidance 0; GPU MiB: nvidia-smi peak; alloc MiB: what burn's allocator held)"
rm -rf "$work"
say "done: golden tests exit $golden, $failed bench rows missing"
# 1 when a golden test failed or a row is missing (a failed or timed-out run: the row says which).
[ "$golden" = 0 ] && [ "$failed" = 0 ]
