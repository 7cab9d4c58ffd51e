#!/bin/bash
# Tiles of the monocular stage (configs/transfer_stage_m.json; issue 16): seeds 0-47 of every tier, two views
# (the stage trains on the reference view alone, so fewer views make the same scenes faster). Seeds < 8000 only;
# validation is on the compare-models tiles (seeds 8000-8009). Deterministic: the same seeds give the same bytes.
# About 9 s a tile on a free core; a tier's seed range that is complete already is skipped.
cd "$(dirname "$0")/.."
G=".venv/bin/python -m georay synth-dataset --progress quiet --size 384 --workers 2"
for spec in "L1 0-23" "L2 0-23" "L3 0-23" "L4 0-23" "L5 0-23" "L1 24-47" "L2 24-47" "L3 24-47" "L4 24-47" "L5 24-47"; do
  set -- $spec
  a=${2%-*}; b=${2#*-}; have=$(ls data-cache/mono/$1/$1_*/scene.json 2>/dev/null | sed "s|/scene.json||" | awk -F_ -v a=$a -v b=$b '$NF>=a && $NF<=b' | wc -l)
  [ "$have" -eq $((b - a + 1)) ] && { echo "have $spec"; continue; }
  $G --tier $1 --seeds $2 --views 2 --out data-cache/mono/$1 && echo "done $spec $(date +%T)"
done
