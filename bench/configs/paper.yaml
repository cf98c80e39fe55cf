# Generalisation to new buildings (the second table): the paper's comparison (Table 1 / Fig. 7 form)
# trained in 12 floor plans and evaluated in 24 never recorded, with the flat IQL learner: 6 methods x
# 3 levels x 3 seeds, about two hours on a 2-core CPU with nothing else running. The primary table is
# the target-domain protocol: bench/configs/target.yaml.
# lspe-offline benchmark --config bench/configs/paper.yaml
# Interrupt it at will: a rerun reuses every finished step (done.json) under `out`.
out: runs/bench-paper
protocol: heldout
learner: iql
levels: [easy, medium, hard]
seeds: [0, 1, 2]
methods: [lspe, lspe_wo_erf, lspe_w_msd, rnd, icm, no_bonus]
references: [oracle, greedy, random]
# One dataset per level x seed, shared by all methods: 24 runs over 12 training layouts, half of
# them driving to the goal; evaluation is on 24 other (held-out) layouts.
runs: 24
layouts: 12
max_run_seconds: 60
success_share: 0.5
image_size: 64
# One pretraining per encoder (lspe for LSPE / LSPE w/o ERF; mico for the rest).
pretrain_steps: 250
pretrain_batch_size: 32
beta: 0.1
bonus_steps: 200
num_samples: 4
ddim_steps: 5
policy_steps: 1500
policy_batch_size: 256
curve_points: 2
eval_episodes: 24
eval_max_steps: 400
num_envs: 6
threads: 1
