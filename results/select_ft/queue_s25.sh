#!/bin/bash
# AS RUN (logs/s25d.sh): took over from results/select_history/queue_s25.sh while the fine-tune trained; it ran the
# selection and the test; its shell was stopped at 09:48 (the test ran to its end), replaced by results/suite_ft_crowded/queue_s25.sh.
# session 25 queue, second part (replaces s25c after its fine-tune training, pid 24379): the fine-tune's suite
# selection; if chosen, its test on the 1000 (rule step 4a) and, if that passes, the suite at 200 a course (4b);
# else policy_mix's bf16 test re-flight to 1000 and the timed collection round if there is time.
cd /work/main
export PYTHONPATH=/tmp/snap25a/src MONOAVOID_GIT_REVISION=aae24c2
M=.venv/bin/monoavoid
while kill -0 24379 2>/dev/null; do sleep 15; done
touch logs/s25_ft.done
mkdir -p out/select_ft && cp -n results/select_suite/policy_mix* out/select_ft/
$M select-policy --runs runs/ft_crowded --top 1 --extra src/monoavoid/weights/policy_mix.safetensors extras/weights/policy_mix150.safetensors --courses paper dense narrow long obstacles clutter moving noisy-odometry overcast dusk fog --episodes 30 --seed 5700000 --workers 2 --out out/select_ft > logs/select_ft.log 2>&1
touch logs/s25_select_ft.done
chosen=$(python3 -c "import json;print(json.load(open('out/select_ft/selection.json'))['chosen'])")
echo "chosen: $chosen"
passed=no
case "$chosen" in
  *ft_crowded*)
    $M evaluate --system rl --policy-weights "$chosen" --depth-weights depth_mix --episodes 1000 --seed 10000 --workers 2 --json results/test_ft_crowded/rl_test.json > logs/test_ft_crowded.log 2>&1
    passed=$(python3 -c "import json;d=json.load(open('results/test_ft_crowded/rl_test.json'));print('yes' if d['completion_rate']>=0.979 and d['collision_rate']<=0.021 else 'no')")
    ;;
esac
echo "test passed: $passed"
touch logs/s25_test_ft.done
if [ "$passed" = yes ]; then
  $M evaluate-suite --system rl --policy-weights "$chosen" --depth-weights depth_mix --courses dense moving clutter obstacles paper narrow long dusk noisy-odometry overcast fog --episodes 200 --workers 2 --out results/suite_ft_crowded > logs/suite_ft_crowded.log 2>&1
  touch logs/s25_suite_ft.done
else
  $M evaluate --system rl --policy-weights policy_mix --depth-weights depth_mix --episodes 1000 --seed 10000 --workers 2 --json results/test_policy_mix_bf16/rl_test.json > logs/test_policy_mix_bf16.log 2>&1
  touch logs/s25_bf16.done
  if [ "$(date +%H%M)" -lt 1030 ]; then
    /usr/bin/time -v $M collect-collision --system hybrid-expert --collision-weights collision_mix --counterfactual --label-every 3 --episodes 1000 --seed 25000000 --course mix --workers 2 --out data/round_he_1000 > logs/round_he_1000.log 2> logs/round_he_1000.time
  fi
fi
touch logs/s25d.done
