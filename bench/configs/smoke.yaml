# CI plumbing check: every method, one level, one seed (the killed-benchmark test runs two seeds for
# real, and the made-up-row tests check mean ± std over seeds),
# everything tiny. The numbers mean nothing; that every artifact appears is the point.
# lspe-offline benchmark --config bench/configs/smoke.yaml --out runs/bench-smoke
out: runs/bench-smoke
levels: [easy]
seeds: [0]
protocol: target
learner: graph
methods: [lspe, lspe_wo_erf, lspe_w_msd, rnd, icm, no_bonus, lspe_penalty, lspe_flat, gcbc, priv_graph]
references: [oracle, random]
runs: 4
layouts: 2
max_run_seconds: 15
image_size: 32
pretrain_steps: 8
pretrain_batch_size: 8
bonus_steps: 8
num_samples: 2
ddim_steps: 2
policy_steps: 40
policy_batch_size: 64
curve_points: 2
eval_episodes: 2
train_layout_episodes: 1
eval_max_steps: 250
data_minutes: [0.5]
data_methods: [lspe]
num_envs: 2
