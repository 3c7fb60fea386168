#!/usr/bin/env bash
# The 10^6-execution fuzz runs of issue 14, one target after the other (logs in runs/);
# run it at low priority: nice -n 19 scripts/fuzz-1m.sh > runs/fuzz-1m.log 2>&1
set -x
cd "$(dirname "$0")/.."
mkdir -p runs
date
command -v cargo-fuzz || cargo install cargo-fuzz --locked
date
cargo +nightly fuzz build --release 2>&1 | tail -3
date
for t in scene_json dataset batch_step env_config; do
  mkdir -p fuzz/corpus/$t
  start=$(date +%s)
  cargo +nightly fuzz run $t fuzz/corpus/$t fuzz/seeds/$t -- -runs=1000000 -max_total_time=3000 -rss_limit_mb=4096 > runs/fuzz-$t.log 2>&1
  rc=$?
  end=$(date +%s)
  echo "$t rc=$rc seconds=$((end-start)) corpus_files=$(ls fuzz/corpus/$t | wc -l) corpus_kb=$(du -sk fuzz/corpus/$t | cut -f1)"
  grep -E "Done|stat::number_of_executed_units|#[0-9]+ *DONE" runs/fuzz-$t.log | tail -2
done
date
