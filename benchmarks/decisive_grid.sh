#!/bin/bash
# The policy grids of the decisive protocol at robomimic's horizon (docs/results.md, "Policy
# benchmark at robomimic's horizon"), one after another. Each is resumable: rerun this script and
# the finished cells are kept, a stopped cell goes on from its last checkpoint.
#
#     benchmarks/decisive_grid.sh [lift] [family-b] [can] [components]   # default: all, in this order
#     benchmarks/decisive_grid.sh unpack                       # the grids' inputs only
#
# The inputs (benchmarks/results/decisive/data) are committed xz-compressed; every call first
# unpacks those missing and checks their bytes against data/SHA256SUMS.
#
# lift: Lift-10 (family A), 7 methods x 5 seeds. family-b: Lift-10 of the held-out operator
# family B (generated from seed 0 on the first run, then committed beside the other inputs), Original, S2I as
# shipped and demo-level selection x 3 seeds. can: Can-30 at 48k iterations, 7 methods x 5 seeds,
# on the pinned annotation of the 3-seed grid's Can-30 S2I (decisive_can_rough). components: the
# account by component on both settings (relabeling rules, true labels, optimization without
# selection) x 3 seeds, in the same folders (Original's cells are shared).
set -euo pipefail
S2I=${S2I:-s2i}
R=benchmarks/results
D=$R/decisive/data
METHODS=original,s2i,s2i_target,s2i_labels10,s2i_labels10_target,demo_discard,l2d_oracle

unpack() {
  local z
  for z in "$D"/*/*.hdf5.xz; do
    [ -f "$z" ] || continue
    [ -f "${z%.xz}" ] || { xz -dc "$z" > "${z%.xz}.tmp" && mv "${z%.xz}.tmp" "${z%.xz}"; }
  done
  (cd "$D" && sha256sum --quiet --ignore-missing -c SHA256SUMS) || { echo "the grids' inputs under $D differ from SHA256SUMS" >&2; exit 1; }
}

# lift and can take the methods (default: METHODS) and further options of `s2i bench run`.
lift() {
  "$S2I" bench run --profile decisive --settings lift-10 --workers 2 -q --methods "${1:-$METHODS}" "${@:2}" \
    --dataset "lift-10=$D/lift-10/mixed.hdf5:$D/lift-10/mixed_expert.hdf5" -o "$R/h400_lift10"
}

family_b() {
  # Generated once from seed 0 (the simulator's bytes differ across CPU families), then kept beside
  # the other inputs, compressed, so that the cells resume on any machine.
  # mixed.hdf5.xz, written last, marks the set as packed.
  local f=$D/lift-10-b h
  if [ ! -f "$f/mixed.hdf5.xz" ]; then
    mkdir -p "$f"
    "$S2I" sim generate --family b --task lift -n 10 --expert-demos 3 -o "$f/mixed.hdf5" -j 2 -q --overwrite
    { grep -v " lift-10-b/" "$D/SHA256SUMS" || true; (cd "$D" && sha256sum lift-10-b/mixed*.hdf5); } > "$D/SHA256SUMS.tmp"
    mv "$D/SHA256SUMS.tmp" "$D/SHA256SUMS"
    for h in mixed.gt.hdf5 mixed_expert.hdf5 mixed_expert.gt.hdf5 mixed.hdf5; do
      xz -9 -c "$f/$h" > "$f/$h.xz.tmp" && mv "$f/$h.xz.tmp" "$f/$h.xz"
    done
  fi
  "$S2I" bench run --profile decisive --settings lift-10 --workers 2 -q --methods original,s2i,demo_discard \
    --seeds 1,42,233 --dataset "lift-10=$f/mixed.hdf5:$f/mixed_expert.hdf5" -o "$R/h400_lift10_b"
}

can() {
  local f=$R/h400_can30/data/can-30
  mkdir -p "$f"
  [ -f "$f/s2i_annotation.json" ] || cp "$R/decisive_can_rough/data/can-30/s2i_annotation.json" "$f/"
  "$S2I" bench run --profile decisive --settings can-30 --iterations 48000 --checkpoint-every 3000 --workers 2 -q \
    --methods "${1:-$METHODS}" "${@:2}" --dataset "can-30=$D/can-30/mixed.hdf5:$D/can-30/mixed_expert.hdf5" -o "$R/h400_can30"
}

components() {  # the account by component: one part of S2I swapped at a time, 3 seeds, both settings
  local m=original,s2i_pace,s2i_reseq,s2i_gt,s2i_gt_pace,s2i_gt_target,s2i_gt_any_target,opt_all_target
  lift "$m" --seeds 1,42,233
  can "$m" --seeds 1,42,233
}

unpack
for grid in "${@:-lift family-b can components}"; do
  for g in $grid; do
    case $g in
      unpack) ;;
      lift) lift ;;
      family-b) family_b ;;
      can) can ;;
      components) components ;;
      *) echo "unknown grid $g (lift, family-b, can, components, unpack)" >&2; exit 2 ;;
    esac
  done
done
