# target.yaml at a size that finishes in about 10 minutes on a 2-core CPU: easy only, on the Go2's
# odometry restarting at every run; LSPE on the pose graph's map and on the raw odometry, no bonus,
# GCBC on the LSPE features, the graph on the true pose, and the greedy / oracle references; 3 seeds.
# lspe-offline benchmark --config bench/configs/quick.yaml
# Interrupt it at will: a rerun reuses every finished step (done.json) under `out`.
out: runs/bench-quick-go2
protocol: target
learner: graph
odometry: go2
odometry_origin: run
levels: [easy]
seeds: [0, 1, 2]
methods: [lspe, lspe_raw_map, no_bonus, gcbc, priv_graph]
references: [oracle, greedy]
# One building per seed: 30 runs of up to 60 s, set down anywhere in it, half of them driving to a
# place in another room (about 16 minutes of driving); 50 new start/goal pairs per seed.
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
eval_max_steps: 600
num_envs: 6
threads: 1
workers: 2
