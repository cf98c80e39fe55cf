runs: 24
layouts: 12
max_run_seconds: 60.0
success_share: 0.5
image_size: 64
pretrain_steps: 250
pretrain_batch_size: 32
beta: 0.1
bonus_steps: 200
num_samples: 4
ddim_steps: 5
policy_steps: 1500
policy_batch_size: 256
state_feature: slip
hindsight: 1.0
curve_points: 2
eval_episodes: 24
eval_max_steps: 400
num_envs: 6
device: auto
threads: 1
progress: true
out: runs/bench-paper
levels:
- easy
- medium
- hard
seeds:
- 0
- 1
- 2
methods:
- lspe
- lspe_wo_erf
- lspe_w_msd
- rnd
- icm
- no_bonus
references:
- oracle
- greedy
- random
