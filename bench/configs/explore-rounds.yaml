# Issue #24, the paper's Algorithm 1 in rounds: explore-tracker.yaml's protocol, sizes, pairs, seeds and
# graph policy (learned places, window tracker, goal margin), with erf-tour exploring in two rounds of
# half the explored minutes each. After round 1 the short recording plus what the robot recorded goes
# through the pipeline (convert, pretrain, relabel, train, evaluate), and round 2 explores with that
# checkpoint and policy: a map that holds what round 1 found, an actor trained on more driving.
# The explorer stays powered and forgets its driver's memory at each run (explore's defaults).
# python bench/explore_success.py --config bench/configs/explore-rounds.yaml
out: runs/bench-explore-rounds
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
drivers: [erf-tour]
first_drivers: 1
explore_rounds: 2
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
