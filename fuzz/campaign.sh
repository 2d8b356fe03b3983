#!/usr/bin/env bash
# A fuzz campaign over every target (or the ones named): each runs for --time seconds
# (600: the 10 minutes of issue 10) into its committed corpus, --jobs at once, niced, with the
# TOML and relay-control dictionaries where they apply; then one line per target of what it
# did (runs, exec/s, coverage, corpus, crashes) in OUT/stats.tsv. Run from anywhere:
#
#   fuzz/campaign.sh --out /tmp/fuzz-campaign [--time 600] [--jobs 2] [TARGET...]
#   (cd fuzz && cargo +nightly fuzz cmin <target>)     # then minimise before committing
#
# Needs the nightly toolchain and cargo-fuzz (fuzz/README.md, "Running"). A crash stops its
# target (libFuzzer's default) and leaves the input in fuzz/artifacts/<target>/.
set -euo pipefail
cd "$(dirname "$0")"
time_s=600 jobs=2 out="" targets=()
while [ $# -gt 0 ]; do
  case "$1" in
    --time) time_s="$2"; shift 2 ;;
    --jobs) jobs="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    -h|--help) sed -n '2,11p' "$0"; exit 0 ;;
    -*) echo "campaign: unknown option $1 (see --help)" >&2; exit 2 ;;
    *) targets+=("$1"); shift ;;
  esac
done
[ -n "$out" ] || { echo "campaign: --out DIR is required" >&2; exit 2; }
mkdir -p "$out"
out="$(cd "$out" && pwd)"
[ ${#targets[@]} -gt 0 ] || mapfile -t targets < <(cargo +nightly fuzz list)
echo "campaign: building ${#targets[@]} target(s)" >&2
nice -n 19 cargo +nightly fuzz build >"$out/build.log" 2>&1 \
  || { echo "campaign: build failed (see $out/build.log)" >&2; exit 1; }

run_one() {
  local t="$1" dict=()
  case "$t" in
    config_master|config_slave|relay_profile) dict=(-dict=dicts/toml.dict) ;;
    relay_control) dict=(-dict=dicts/relay_control.dict) ;;
  esac
  mkdir -p "corpus/$t"
  echo "campaign: $t started $(date -u +%T)" >&2
  local rc=0
  nice -n 19 cargo +nightly fuzz run "$t" "corpus/$t" -- -max_total_time="$time_s" -timeout=10 \
    -print_final_stats=1 "${dict[@]}" >"$out/$t.log" 2>&1 || rc=$?
  echo "$rc" >"$out/$t.rc"
  echo "campaign: $t ended $(date -u +%T), exit $(cat "$out/$t.rc")" >&2
}

running=0
for t in "${targets[@]}"; do
  run_one "$t" &
  running=$((running + 1))
  if [ "$running" -ge "$jobs" ]; then
    wait -n || true
    running=$((running - 1))
  fi
done
wait || true

# libFuzzer's last status line ("#N DONE cov: C ft: F corp: K/B exec/s: E ...") and its
# final stats, per target.
printf 'target\texit\truns\texec_per_s\tcov\tft\tcorpus\tcrash_inputs\n' >"$out/stats.tsv"
for t in "${targets[@]}"; do
  log="$out/$t.log"
  last=$(grep -E '^#[0-9]+' "$log" | tail -1 || true)
  runs=$(grep -oE 'stat::number_of_executed_units: +[0-9]+' "$log" | awk '{print $2}' | tail -1 || true)
  eps=$(grep -oE 'stat::average_exec_per_sec: +[0-9]+' "$log" | awk '{print $2}' | tail -1 || true)
  cov=$(sed -nE 's/.* cov: ([0-9]+).*/\1/p' <<<"$last")
  ft=$(sed -nE 's/.* ft: ([0-9]+).*/\1/p' <<<"$last")
  corp=$(sed -nE 's/.* corp: ([0-9]+\/[0-9]+[a-zA-Z]*).*/\1/p' <<<"$last")
  crashes=$(ls "artifacts/$t" 2>/dev/null | grep -cE '^(crash|timeout|oom|leak)-' || true)
  printf '%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\n' "$t" "$(cat "$out/$t.rc" 2>/dev/null || echo '?')" \
    "${runs:-?}" "${eps:-?}" "${cov:-?}" "${ft:-?}" "${corp:-?}" "${crashes:-0}" >>"$out/stats.tsv"
done
column -t -s $'\t' "$out/stats.tsv" >&2
