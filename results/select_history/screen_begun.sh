#!/bin/bash
# after the n-step / replay screens: their selection, and the history-3 screen (issue 18 item 3); history 6 dropped for time
cd /work/main
while [ ! -f logs/screen.done ]; do sleep 30; done
export PYTHONPATH=/tmp/snap24b/src MONOAVOID_GIT_REVISION=aff200e
common="--depth estimated --depth-weights depth_mix --inputs track --course mix --penalty-schedule 20:150000 --envs 2 --eval-every 30000 --eval-episodes 20 --seed 0"
.venv/bin/monoavoid train-policy $common --history 3 --out runs/screen/history3 > logs/screen_history3.log 2>&1 &
.venv/bin/monoavoid select-policy --runs runs/screen/nstep5 runs/screen/replay50k --courses paper mix --episodes 50 --workers 2 --out out/select_screen > logs/select_screen.log 2>&1
touch logs/select_screen.done
wait
touch logs/screen2.done
