# target.yaml's protocol and odometry (the Go2's, restarting at every run) with every row of the paper's
# comparison (LSPE, w/o ERF, w MSD, RND, ICM, no bonus), the raw-odometry map, GCBC and the graph on the
# true pose; 3 levels x 3 seeds, 5 for LSPE and no bonus. Longer than target.yaml (a second encoder per
# dataset, six more rows); not yet run.
# lspe-offline benchmark --config bench/configs/target-all-rows.yaml
out: runs/bench-target-go2-all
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
