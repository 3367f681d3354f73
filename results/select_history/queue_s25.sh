#!/bin/bash
# AS RUN (2026-12-25, session 25, logs/s25c.sh): it waited for the history training (begun by logs/s25a.sh from the
# same checkpoint command), ran its selection, and started the
# fine-tune's training; its shell was stopped at 09:13 (the training ran on) and replaced by results/select_ft/queue_s25.sh,
# which repeats the lines after the training with a changed plan. Kept as the record of what flew this folder.
# session 25 queue (replaces s25a/s25b): the history-3 screen's training (already running, pid 22593) and selection;
# the crowded fine-tune (docs/policy.md "A fine-tune on crowded courses"), its suite selection and, if chosen, its
# test; then policy_mix's bf16 test re-flight to 1000; then the timed collection round if there is time.
cd /work/main
export PYTHONPATH=/tmp/snap25a/src MONOAVOID_GIT_REVISION=aae24c2
M=.venv/bin/monoavoid
while kill -0 22593 2>/dev/null; do sleep 15; done
touch logs/s25_train.done
$M select-policy --runs runs/screen/history3 --courses paper mix --episodes 50 --workers 2 --out out/select_history > logs/select_history.log 2>&1
touch logs/s25_select.done
$M train-policy --init-weights src/monoavoid/weights/policy_mix.safetensors --lr 1e-4 --penalty-schedule 20:60000 --depth estimated --depth-weights depth_mix --inputs track --course extras/courses/crowded.toml --envs 2 --eval-every 10000 --eval-episodes 20 --seed 0 --out runs/ft_crowded > logs/ft_crowded.log 2>&1
touch logs/s25_ft.done
mkdir -p out/select_ft && cp -n results/select_suite/policy_mix* out/select_ft/
$M select-policy --runs runs/ft_crowded --top 1 --extra src/monoavoid/weights/policy_mix.safetensors extras/weights/policy_mix150.safetensors --courses paper dense narrow long obstacles clutter moving noisy-odometry overcast dusk fog --episodes 30 --seed 5700000 --workers 2 --out out/select_ft > logs/select_ft.log 2>&1
touch logs/s25_select_ft.done
chosen=$(python3 -c "import json;print(json.load(open('out/select_ft/selection.json'))['chosen'])")
echo "chosen: $chosen"
case "$chosen" in
  *ft_crowded*) $M evaluate --system rl --policy-weights "$chosen" --depth-weights depth_mix --episodes 1000 --seed 10000 --workers 2 --json results/test_ft_crowded/rl_test.json > logs/test_ft_crowded.log 2>&1 ;;
esac
touch logs/s25_test_ft.done
$M evaluate --system rl --policy-weights policy_mix --depth-weights depth_mix --episodes 1000 --seed 10000 --workers 2 --json results/test_policy_mix_bf16/rl_test.json > logs/test_policy_mix_bf16.log 2>&1
touch logs/s25_bf16.done
if [ "$(date +%H%M)" -lt 1030 ]; then
  /usr/bin/time -v $M collect-collision --system hybrid-expert --collision-weights collision_mix --counterfactual --label-every 3 --episodes 1000 --seed 25000000 --course mix --workers 2 --out data/round_he_1000 > logs/round_he_1000.log 2> logs/round_he_1000.time
fi
touch logs/s25c.done
