#!/bin/bash
# Unbounded pilots of the n-agent suite's programs (results/n_agents.md, "Pilots"): each
# program of `twoobserve suite` on the three n-agent maps runs unbounded (10 seeds x 10,000
# episodes, float64, no evaluation) for at most 300 s in a process pinned to one core, two
# queues side by side (one per core of a 2-core machine). js and mmdp on four agents are not
# run: the memory estimate refuses them. Then `python scripts/pilot_table.py DIR` makes the
# table.
#
#   scripts/n_agent_pilots.sh DIR
set -u
dir=${1:?usage: scripts/n_agent_pilots.sh DIR}
mkdir -p "$dir"
one() { # core map learner tag [--set ...]
  core=$1; map=$2; learner=$3; tag=$4; shift 4
  start=$(date +%s.%N)
  taskset -c "$core" timeout 300 python -m twoobserve_jax run --map "$map" --learner "$learner" \
    --seeds 10 --episodes 10000 --workers 1 --eval 0 --force --out "$dir/out_$core" "$@" \
    > "$dir/log_${map}_${tag}.txt" 2>&1
  rc=$?
  end=$(date +%s.%N)
  echo "$map $tag rc=$rc wall=$(echo "$end - $start" | bc)" >> "$dir/summary.txt"
}
queue0() {
  one 0 tunnel_to_goal_4 il il
  one 0 tunnel_to_goal_4 2observe 2observe
  one 0 tunnel_to_goal_4 loc loc
  one 0 tunnel_to_goal_3 il il
  one 0 tunnel_to_goal_3 js js
  one 0 tunnel_to_goal_3 2observe 2observe
  one 0 tunnel_to_goal_4 cq cq
  one 0 tunnel_to_goal_4 2observe onehot --set features=onehot
}
queue1() {
  one 1 four_robot il il
  one 1 four_robot 2observe 2observe
  one 1 four_robot loc loc
  one 1 four_robot js js
  one 1 tunnel_to_goal_3 loc loc
  one 1 tunnel_to_goal_3 mmdp mmdp
  one 1 tunnel_to_goal_3 cq cq
  one 1 tunnel_to_goal_3 2observe onehot --set features=onehot
  one 1 four_robot cq cq
  one 1 four_robot 2observe onehot --set features=onehot
}
queue0 & queue1 & wait
rm -rf "$dir/out_0" "$dir/out_1"
