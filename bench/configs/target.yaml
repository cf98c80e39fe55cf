# The paper's real-robot protocol (Table 1, "RealEnv") on odometry as a Go2 reports it: per level and
# seed one building, 30 recorded runs of up to 60 s set down anywhere in it, their /odom integrated
# from the body's motion with drift and restarting at (0, 0, 0) on every run (a power-up per run: the
# runs share no frame), and 50 new start/goal pairs there, the goal given once at the start and
# carried by the robot's own drifting odometry. The graph learner's places come from the pose graph
# (lspe_offline.mapping); the raw-odometry row builds them on the odometry as recorded; the graph on
# the true pose is the diagnostic. The paper's comparison rows and GCBC beside them. 3 levels x 3
# seeds, 5 for LSPE and no bonus. target-session.yaml: the same robot, one odometry frame per bag;
# target-exact.yaml: the simulator's exact odometry, as measured before.
# lspe-offline benchmark --config bench/configs/target.yaml
# Interrupt it at will: a rerun reuses every finished step (done.json) under `out`.
out: runs/bench-target-go2
protocol: target
learner: graph
odometry: go2
odometry_origin: run
levels: [easy, medium, hard]
seeds: [0, 1, 2]
methods: [lspe, lspe_raw_map, lspe_wo_erf, lspe_w_msd, rnd, icm, no_bonus, gcbc, priv_graph]
references: [oracle, greedy, random]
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
# LSPE and no bonus, the rows the comparison rests on, get seeds 3 and 4 too (5 in all).
extra_seeds: [3, 4]
extra_methods: [lspe, no_bonus]
workers: 2
