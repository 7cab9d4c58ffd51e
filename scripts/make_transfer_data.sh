#!/bin/bash
# Tiles of the transfer training (configs/transfer_stage_a.json, _b.json, _c.json; issue 13): seeds < 8000 per tier,
# exactly the tiles stage B was trained on (L1, L2, L4: seeds 0-47; L3, L5: 0-23) and, for stage C, L3 seeds 24-47. The validation tiles of the
# choices (seeds 8000-8003, 3 views) are made by georay compare-models / calibrate in their --tiles folder.
# Deterministic: the same seeds give the same bytes.
# Re-running re-makes every tile (about 25 s each on a free core); a tier's seed range that is
# complete already (a scene.json per seed) is skipped.
cd "$(dirname "$0")/.."
G=".venv/bin/python -m georay synth-dataset --progress quiet --size 384 --workers 2"
for spec in "L1 0-23 4" "L2 0-23 4" "L4 0-23 3" "L5 0-23 5" "L3 0-23 4" "L1 24-47 4" "L2 24-47 4" "L4 24-47 3" "L3 24-47 4"; do
  set -- $spec
  a=${2%-*}; b=${2#*-}; have=$(ls data-cache/train/$1/$1_*/scene.json 2>/dev/null | sed "s|/scene.json||" | awk -F_ -v a=$a -v b=$b '$NF>=a && $NF<=b' | wc -l)
  [ "$have" -eq $((b - a + 1)) ] && { echo "have $spec"; continue; }
  $G --tier $1 --seeds $2 --views $3 --out data-cache/train/$1 && echo "done $spec $(date +%T)"
done
