#!/bin/bash
# isolated A/B: the short recording's policy trained 6000 steps instead of 2000 (is the explorer's policy undertrained?)
s=$1; src=/work/bench-runs/explore-thin/hard/seed-$s/operator-short/lspe; out=/work/bench-runs/steps-ab/seed-$s
mkdir -p $out
sed -e "s#^out: .*#out: $out/train#" -e "s#^progress: .*#progress: false#" -e "s#^steps: .*#steps: 6000#" -e "s#^save_every: .*#save_every: 6000#" $src/train/config.yaml > $out/train.yaml
sed -e "s#^out: .*#out: $out/evaluate#" -e "s#^policy: .*#policy: $out/train/policy#" -e "s#^progress: .*#progress: false#" $src/evaluate/config.yaml > $out/eval.yaml
export HF_HUB_OFFLINE=1
/work/main/.venv/bin/lspe-offline train-policy --config $out/train.yaml && /work/main/.venv/bin/lspe-offline evaluate --config $out/eval.yaml
