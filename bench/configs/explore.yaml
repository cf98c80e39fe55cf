# Issue #24: does letting the robot record pay? Per level and seed, the target protocol's building and
# sizes (target.yaml: the Go2's odometry restarting per run, 30 operator runs of up to 60 s, about 16 min);
# LSPE trained on the operator's 30 runs, on its first 8 (about 4 min), and on those 8 plus what each
# exploration driver recorded by itself (explore, started from the 8 runs' checkpoint and policy) for
# as long as the operator drove beyond them, in runs of 4 min (the robot stays powered: its map and
# odometry persist for a run). Every row of a (level, seed) on the same 50 new pairs.
# python bench/explore_success.py --config bench/configs/explore.yaml
out: runs/bench-explore
protocol: target
learner: graph
odometry: go2
odometry_origin: run
levels: [hard, medium]
seeds: [0, 1, 2, 3, 4]
drivers: [erf, erf-map, random, rnd, icm, noisynet, erf-tour]
first_drivers: 2
operator_runs: 8
method: lspe
runs: 30
max_run_seconds: 60
success_share: 0.5
image_size: 64
explore_run_seconds: 240
collision_budget: 20
cell: 0.5
step_minutes: 1.0
pretrain_steps: 600
pretrain_batch_size: 32
beta: 0.01
bonus_steps: 200
num_samples: 8
ddim_steps: 10
policy_steps: 2000
policy_batch_size: 256
curve_points: 1
eval_episodes: 50
eval_max_steps: 900
num_envs: 6
references: [greedy]
threads: 1
workers: 2
