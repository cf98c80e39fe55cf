# The target protocol as it was measured before the odometry issue: the simulator's exact /odom (the
# world frame, shared by every run) and the graph learner's places on it as recorded. Kept to reproduce
# the exact-odometry numbers (bench/results/target-recover-2026-12-15); target.yaml is the robot's odometry.
# The paper's real-robot protocol (Table 1, "RealEnv"): recorded runs and evaluation in one building
# per level and seed. Every row of the paper's comparison with the graph learner, the bonus used as a
# penalty and a beta sweep, the flat IQL learner and GCBC on the same features, and the privileged
# diagnostics (each learner on the true pose); data curve on easy. 3 levels x 3 seeds.
# lspe-offline benchmark --config bench/configs/target-exact.yaml
# Interrupt it at will: a rerun reuses every finished step (done.json) under `out`.
out: runs/bench-target
protocol: target
learner: graph
odometry: exact
place_poses: odometry
levels: [easy, medium, hard]
seeds: [0, 1, 2]
methods: [lspe, lspe_wo_erf, lspe_w_msd, rnd, icm, no_bonus, lspe_penalty, lspe_beta_x0.1, lspe_beta_x10,
          lspe_flat, no_bonus_flat, gcbc, priv_iql, priv_gcbc, priv_graph]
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
data_minutes: [7.5, 15, 30]
data_methods: [lspe, no_bonus]
# LSPE and no bonus, the rows the comparison rests on, get seeds 3 and 4 too (5 in all).
extra_seeds: [3, 4]
extra_methods: [lspe, no_bonus]
workers: 2
