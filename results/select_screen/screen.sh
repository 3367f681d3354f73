#!/bin/bash
# issue 18 item 3 screens: the second recipe (lambda 20 alone, 150k, mix, track inputs, depth_mix), seed 0, one flag changed each
cd /work/main
export PYTHONPATH=/tmp/snap24/src MONOAVOID_GIT_REVISION=10a7995
common="--depth estimated --depth-weights depth_mix --inputs track --course mix --penalty-schedule 20:150000 --envs 2 --eval-every 30000 --eval-episodes 20 --seed 0"
.venv/bin/monoavoid train-policy $common --n-step 5 --out runs/screen/nstep5 > logs/screen_nstep5.log 2>&1 &
.venv/bin/monoavoid train-policy $common --replay-capacity 50000 --out runs/screen/replay50k > logs/screen_replay50k.log 2>&1 &
wait
touch logs/screen.done
