#!/bin/bash
# train-policy with 4000 steps instead of 2000 for one (row, seed), then evaluate on the row's pairs
row=$1; seed=$2
src=/work/bench-runs/explore-chain/hard/seed-$seed/$row/lspe
dst=/work/bench-runs/steps4k/$row-$seed
mkdir -p $dst
sed -e "s|^out: .*|out: $dst/train|" -e "s|^steps: 2000|steps: 4000|" $src/train/config.yaml > $dst/train.yaml
sed -e "s|^out: .*|out: $dst/evaluate|" -e "s|^policy: .*|policy: $dst/train/policies/step-0004000|" $src/evaluate/config.yaml > $dst/evaluate.yaml
export HF_HUB_OFFLINE=1 PYTHONPATH=/work/main
/work/main/.venv/bin/lspe-offline train-policy --config $dst/train.yaml --no-progress > $dst/train.log 2>&1 || exit 1
/work/main/.venv/bin/lspe-offline evaluate --config $dst/evaluate.yaml --no-progress > $dst/evaluate.log 2>&1
grep -h "success" $dst/evaluate.log | tail -1
