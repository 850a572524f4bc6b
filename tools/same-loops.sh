#!/usr/bin/env bash
# Whether two builds of wdsmpc run the same closed loops: every column of every step's CSV
# but the solve time, on the loops that cover the solver's paths (the Barcelona-size preset
# in every strategy, warm-only, at Np = 48 and 168, generated 8- and 32-tank networks, the
# reference network). A change meant to keep every floating-point operation must print
# `same` on every line.
#
#   tools/same-loops.sh OLD_BINARY NEW_BINARY
#
# Takes about 20 s on a fast 2-core machine. Exit status 1 if any loop differs.
set -euo pipefail
old=$1
new=$2
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# The networks, written by the old binary (the generator is deterministic).
gen() { "$old" generate "$@" >/dev/null 2>&1; }
gen --preset barcelona --hours 3 --out "$work/bar3.toml"
gen --preset barcelona --hours 12 --out "$work/bar12.toml"
gen --preset barcelona --hours 4 --horizon 48 --out "$work/b48.toml"
gen --preset barcelona --hours 3 --horizon 168 --out "$work/b168.toml"
gen --tanks 8 --hours 24 --out "$work/t8.toml"
gen --tanks 32 --hours 12 --out "$work/t32.toml"
for f in bar12 b168; do
  sed 's/^starts = \["warm", "hold"\]/starts = ["warm"]/' "$work/$f.toml" >"$work/${f}w.toml"
done

# One step's CSV row without its solve time.
without_time() {
  awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) if ($i == "solve_time_s") t = i }
           { line = ""; for (i = 1; i <= NF; i++) if (i != t) line = line $i ","; print line }' "$1"
}

status=0
cases="bar3:none bar3:ib bar3:dib bar3:idib bar12w:idib b168w:idib b48:none
       t8:none t8:idib t32:idib t32:dib reference:none reference:idib"
for case in $cases; do
  network=${case%%:*}
  strategy=${case##*:}
  config=()
  [ "$network" = reference ] || config=(--config "$work/$network.toml")
  for side in old new; do
    binary=${!side}
    "$binary" "${config[@]}" run --strategy "$strategy" --no-plots --out "$work/$side" >/dev/null 2>&1
    without_time "$work/$side/$strategy.csv" >"$work/$side.txt"
  done
  if cmp -s "$work/old.txt" "$work/new.txt"; then
    echo "same  $network $strategy"
  else
    echo "DIFF  $network $strategy"
    status=1
  fi
done
exit $status
