# Issue #24, erf-doors that scores a door down each time a travel to it fails (erf-reach), so that
# it leaves the doors its policy cannot drive through: explore-tracker.yaml's protocol, sizes, pairs,
# seeds and graph policy (learned places, window tracker, goal margin), explored by erf-reach.
# python bench/explore_success.py --config bench/configs/explore-reach.yaml
out: runs/bench-explore-reach
protocol: target
learner: graph
odometry: go2
odometry_origin: run
place_descriptor: learned
track_window: 240
track_votes: 2
track_goal_margin: 1.0
levels: [hard]
seeds: [0, 1, 2, 3, 4]
drivers: [erf-reach]
first_drivers: 1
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
