#!/usr/bin/env bash
# Coverage-guided fuzzing of the hostile-input targets (fuzzing/src/targets) with
# cargo-fuzz and libFuzzer, on the nightly toolchain; the corpora in
# fuzzing/fuzz/corpus/<target> grow in place and are minimised after each run.
#
#   scripts/fuzz.sh list                   the targets
#   scripts/fuzz.sh TARGET [SECONDS]       fuzz one target (default 600 s)
#   scripts/fuzz.sh all [SECONDS]          every target in turn
#   scripts/fuzz.sh TARGET FILE            reproduce one input (a crash artifact)
#
# Each run prints libFuzzer's final line (executions, exec/s) and leaves crashes in
# fuzzing/fuzz/artifacts/<target>/. CI does not fuzz: it replays the kept corpora on
# stable (cargo test -p fuzzing). Needs `rustup toolchain install nightly` and
# `cargo install cargo-fuzz`.
set -euo pipefail
cd "$(dirname "$0")/../fuzzing"
# anyhow errors are a normal outcome of most inputs: no backtrace for each one.
export RUST_LIB_BACKTRACE=0 RUST_BACKTRACE=0
targets=$(sed -n 's/^    ("\([a-z_]*\)", targets::.*/\1/p' src/lib.rs)

fuzz_one() {
  local target=$1 seconds=$2 timeout=10
  # These build the twin (a convex decomposition, a settle): 0.5 s for the scanned mug
  # on the stable build, over 10 s instrumented with the sanitizer.
  case "$target" in scene_mesh|urdf) timeout=60 ;; esac
  mkdir -p "fuzz/corpus/$target" "fuzz/artifacts/$target"
  echo "== $target: ${seconds} s"
  # Absolute: the run_config target works from the repository root (its example paths).
  cargo +nightly fuzz run --release "$target" "$PWD/fuzz/corpus/$target" -- \
    -max_total_time="$seconds" -rss_limit_mb=2048 -timeout="$timeout" -print_final_stats=1 2>&1 \
    | grep -E '^(#[0-9]+.*DONE|stat::|==[0-9]+==|SUMMARY|Done)|panicked|artifact_prefix|Test unit written' || true
  # Keep the smallest set of inputs that covers what the run found.
  cargo +nightly fuzz cmin --release "$target" "fuzz/corpus/$target" 2>&1 | grep -E 'MERGE-OUTER: [0-9]+ new files' || true
}

case "${1:-list}" in
  list) echo "$targets" ;;
  all) for t in $targets; do fuzz_one "$t" "${2:-600}"; done ;;
  *)
    grep -qx "$1" <<<"$targets" || { echo "unknown target $1; scripts/fuzz.sh list" >&2; exit 2; }
    if [ -n "${2:-}" ] && [ -f "$2" ]; then
      cargo +nightly fuzz run --release "$1" "$2"
    else
      fuzz_one "$1" "${2:-600}"
    fi
    ;;
esac
