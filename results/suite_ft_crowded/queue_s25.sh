#!/bin/bash
# AS RUN (logs/s25e.sh): took over from results/select_ft/queue_s25.sh during the test flight; stopped at 11:06
# after the suite flights, during policy_mix's bf16 re-flight (its 22 extra episodes not kept).
# session 25 queue, third part (replaces s25d after its test flight, pid 26661): the fine-tune runs the rule's
# test but is too slow to ship (docs/policy.md); the machine goes first to issue 19's timed collection round
# (idle), then to the fine-tune on the suite's three crowded courses (200 each), then policy_mix's bf16 re-flight.
cd /work/main
export PYTHONPATH=/tmp/snap25a/src MONOAVOID_GIT_REVISION=aae24c2
M=.venv/bin/monoavoid
while kill -0 26661 2>/dev/null; do sleep 10; done
touch logs/s25_test_ft.done
/usr/bin/time -v $M collect-collision --system hybrid-expert --collision-weights collision_mix --counterfactual --label-every 3 --episodes 1000 --seed 25000000 --course mix --workers 2 --out data/round_he_1000 > logs/round_he_1000.log 2> logs/round_he_1000.time
touch logs/s25_round.done
$M evaluate-suite --system rl --policy-weights runs/ft_crowded/snapshots/steps_0020000.safetensors --depth-weights depth_mix --courses dense moving clutter --episodes 200 --workers 2 --out results/suite_ft_crowded > logs/suite_ft_crowded.log 2>&1
touch logs/s25_suite_ft.done
$M evaluate --system rl --policy-weights policy_mix --depth-weights depth_mix --episodes 1000 --seed 10000 --workers 2 --json results/test_policy_mix_bf16/rl_test.json > logs/test_policy_mix_bf16.log 2>&1
touch logs/s25e.done
