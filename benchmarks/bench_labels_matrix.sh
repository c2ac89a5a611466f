#!/bin/bash
# The labels benchmark over sets x families x seeds (benchmarks/bench_labels.py), in passes of
# growing budget: every labeling is resumable, so a later pass (or a rerun after an interrupt)
# goes on where the last one stopped. Data are generated from seed 0 into DATA (not committed:
# each results file records the data's digest).
#
#     DATA=/tmp/s2i_labels_data benchmarks/bench_labels_matrix.sh [PASS...]
#
# Passes: 10 (every set, seed 0, query and random, careful user, up to 10 labels), 20, 40,
# careless (seed 0, up to 20 labels), seeds (seeds 1 and 2, up to 20 labels), any (the "any
# perturbed step" truth, seed 0, up to 20 labels; results under OUT_any).
set -euo pipefail
DATA=${DATA:-/tmp/s2i_labels_data}
OUT=${OUT:-benchmarks/results/bench_labels}
S2I=${S2I:-s2i}
PY=${PY:-python}
SETS=(lift-30:b lift-30:c can-30:a lift-30:a can-30:b can-30:c square-50:a square-50:b square-50:c)
mkdir -p "$DATA" "$OUT"

data() {  # set family -> path of the mixed set (generated once)
  local set=$1 fam=$2 task=${1%-*} n=${1#*-}
  local f="$DATA/${set}_${fam}.hdf5"
  if [ ! -f "$f" ]; then
    if [ "$fam" = a ]; then
      "$S2I" sim generate --subset "$set" --expert-demos 3 -o "$f" -j 1 -q --overwrite >&2
    else
      "$S2I" sim generate --family "$fam" --task "$task" -n "$n" --expert-demos 3 -o "$f" -j 1 -q --overwrite >&2
    fi
  fi
  echo "$f"
}

labeling() {  # set:family strategy user seed budget [extra option, results folder]
  local set=${1%:*} fam=${1#*:}
  local f
  f=$(data "$set" "$fam")
  "$PY" benchmarks/bench_labels.py --data "$f" --expert "${f%.hdf5}_expert.hdf5" --strategy "$2" --user "$3" \
    --seed "$4" --budget "$5" --train-threads 1 ${6:-} --out "${7:-$OUT}/${set}_${fam}_$2_$3_seed$4.json"
}

for pass in "${@:-10 20 careless seeds 40}"; do
  for p in $pass; do
    for s in "${SETS[@]}"; do
      case $p in
        10|20|40) for st in query random; do labeling "$s" "$st" careful 0 "$p"; done ;;
        careless) for st in query random; do labeling "$s" "$st" careless 0 20; done ;;
        seeds) for sd in 1 2; do for st in query random; do labeling "$s" "$st" careful "$sd" 20; done; done ;;
        any) mkdir -p "${OUT}_any"
             for st in query random; do labeling "$s" "$st" careful 0 20 "--truth any" "${OUT}_any"; done ;;
      esac
    done
  done
done
