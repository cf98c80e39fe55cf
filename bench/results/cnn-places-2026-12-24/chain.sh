#!/bin/bash
# train the product CNN then drive the changed-day tuning pairs with the default tracker
L=$1; S=$2
cd /work/main
export HF_HUB_OFFLINE=1 PYTHONPATH=/work/main/bench:/work/main
.venv/bin/python /work/diag/seq/cnn_product.py $L $S
CNN_KIND=product .venv/bin/python /work/diag/seq/drive_cnn.py --bench /work/bench-runs/target-days --levels $L --seeds $S --day changed --pair-seed 1000 --modes deployed --setting track --out /work/diag/seq/drive-product.jsonl
