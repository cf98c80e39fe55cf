# The paper's real-robot protocol (Table 1, "RealEnv") on odometry as a Go2 reports it: per level and
# seed one building, 30 recorded runs of up to 60 s set down anywhere in it, their /odom integrated
# from the body's motion with drift and restarting at (0, 0, 0) on every run (a power-up per run: the
# runs share no frame), and 50 new start/goal pairs there, the goal given once at the start and
# carried by the robot's own drifting odometry. Rows: LSPE on the pose graph's map (the headline, 5
# seeds), LSPE on the raw-odometry map (what the pose graph is for) and the graph learner on the true
# pose (diagnostic); the oracle and greedy references. 3 levels x 3 seeds (5 for LSPE).
# target-all-rows.yaml: every row of the paper's comparison on this odometry; target-session.yaml: one
# odometry frame per bag; target-exact.yaml: the simulator's exact odometry, as measured before.
# lspe-offline benchmark --config bench/configs/target.yaml
out: runs/bench-target-go2
protocol: target
learner: graph
odometry: go2
odometry_origin: run
levels: [easy, medium, hard]
seeds: [0, 1, 2]
methods: [lspe, lspe_raw_map, priv_graph]
references: [oracle, greedy]
runs: 30
max_run_seconds: 60
success_share: 0.5
image_size: 64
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
threads: 1
# LSPE, the row the acceptance rests on, gets seeds 3 and 4 too (5 in all).
extra_seeds: [3, 4]
extra_methods: [lspe]
workers: 2
