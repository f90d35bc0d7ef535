#!/usr/bin/env bash
# Builds the kit scripts/gpu-check.sh runs from, for a GPU machine without network: the avdc-train binary and
# avdc-train's test binary (the golden parity tests) with the vulkan feature, stripped, and the Vulkan loader
# package for a machine that lacks one. Prints the kit's size and the paths to carry beside the working tree.
#
#   scripts/gpu-kit.sh [release|dev]
# release (default): optimised binaries, for timings. dev: the binaries of CI's test build, no extra build (its
# avdc-train has the fault-injection test hooks compiled in, which only AVDC_FAULT_* variables arm).
set -euo pipefail
cd "$(dirname "$0")/.."
profile="${1:-release}"
kit="${KIT:-gpu-kit}"
case "$profile" in
  release) flag=(--release) ;;
  dev) flag=() ;;
  *) echo "usage: $0 [release|dev]" >&2; exit 2 ;;
esac
# The same features as CI's test build, so that a dev kit reuses that build.
features="avdc/ffmpeg,avdc-train/vulkan"
rm -rf "$kit" && mkdir -p "$kit"
if [ "$profile" = release ]; then
  cargo build --release --workspace --features "$features" --bin avdc-train
fi
tests_json="$(cargo test "${flag[@]}" --workspace --features "$features" --test it --no-run \
  --message-format=json)"
test_bin="$(printf '%s\n' "$tests_json" | python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if (m.get("reason") == "compiler-artifact" and m.get("executable")
            and m["target"]["name"] == "it" and m["manifest_path"].endswith("/train/Cargo.toml")):
        print(m["executable"])
' | tail -n 1)"
[ -n "$test_bin" ] || { echo "no test binary of avdc-train found in cargo's output" >&2; exit 1; }
target="${CARGO_TARGET_DIR:-target}"
dir=$([ "$profile" = release ] && echo release || echo debug)
# Stripped and gzipped: two binaries with burn's GPU backends are over the 64 MiB a device session may carry
# (a stripped dev-profile avdc-train alone is ~100 MB, ~25 MB gzipped). gpu-check.sh unpacks them.
for pair in "$target/$dir/avdc-train:avdc-train" "$test_bin:avdc-train-it"; do
  src="${pair%%:*}" name="${pair##*:}"
  strip -o "$kit/$name" "$src"
  gzip -9 "$kit/$name"
done
# The loader, unpacked by gpu-check.sh only where the machine has none (NVIDIA's driver brings the ICD).
(cd "$kit" && apt-get download libvulkan1 >/dev/null)
du -sh "$kit"/*
echo "carry: [\"$kit\"]  (limit 64 MiB; this kit: $(du -sm "$kit" | cut -f1) MiB)"
