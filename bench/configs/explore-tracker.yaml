# Issue #24 with the deployment-day work's tracker (issue #22): does the exploration benchmark's gap to
# the operator's 16 minutes close when the robot localises as well as it now can? explore.yaml's
# protocol, sizes, pairs and seeds (hard), its two map drivers, and every row's graph policy trained
# with the learned place descriptor (bench/explore_places.py measured it on these recordings), the
# window tracker (240 steps, 2 votes) and the goal margin (1 m): target-days.yaml's settings, without
# its changing days. The explorers drive with the short recording's policy, so its tracker too.
# Since a1014fa the explorer stays powered (explore --stay-powered, its odometry running on across runs);
# at 3ce7a02 it restarted every run. Both runs: README, Results, Exploration 2026-12-24.
# python bench/explore_success.py --config bench/configs/explore-tracker.yaml
out: runs/bench-explore-tracker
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
drivers: [erf-tour, erf-map]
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
