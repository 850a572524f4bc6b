#!/usr/bin/env bash
# Alternated closed loops of two builds of wdsmpc: each pair runs the old build, then the new,
# and prints the median step time of each run; at the end, the median over the runs of each
# build and the median of the pairs' ratios (new / old). On a shared machine whose speed
# drifts, the ratio of runs made beside each other is what separates a change from the drift;
# a build against itself reads within about 1 % here, and code layout alone moves 1–2 %.
#
#   tools/alternate.sh OLD_BINARY NEW_BINARY CONFIG STRATEGY [PAIRS]
#
# CONFIG is a configuration file (e.g. from `wdsmpc generate`); PAIRS defaults to 6.
set -euo pipefail
old=$1
new=$2
config=$3
strategy=$4
pairs=${5:-6}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# The median step time [ms] in a run's summary.json (one strategy in it).
median_ms() {
  tr -d ' \n' <"$1" |
    grep -o '"solve_time_s":{[^}]*}' |
    grep -o '"median":[-0-9.eE+]*' | head -1 | cut -d: -f2 |
    awk '{ printf "%.3f\n", $1 * 1000 }'
}
median() { sort -g | awk '{ v[NR] = $1 } END { print (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2 }'; }

for i in $(seq 1 "$pairs"); do
  for side in old new; do
    binary=${!side}
    "$binary" --config "$config" run --strategy "$strategy" --no-plots --out "$work/$side" >/dev/null 2>&1
    median_ms "$work/$side/summary.json" >>"$work/$side.ms"
  done
  printf 'pair %d: old %s ms, new %s ms\n' "$i" "$(tail -1 "$work/old.ms")" "$(tail -1 "$work/new.ms")"
done
paste "$work/old.ms" "$work/new.ms" | awk '{ print $2 / $1 }' >"$work/ratios"
printf 'median: old %s ms, new %s ms; median ratio new/old %.3f over %d pairs\n' \
  "$(median <"$work/old.ms")" "$(median <"$work/new.ms")" "$(median <"$work/ratios")" "$pairs"
