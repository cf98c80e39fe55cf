runs: 30
layouts: 6
max_run_seconds: 60.0
success_share: 0.5
protocol: target
learner: graph
image_size: 64
pretrain_steps: 600
pretrain_batch_size: 32
beta: 0.01
bonus_steps: 200
num_samples: 8
ddim_steps: 10
policy_steps: 2000
policy_batch_size: 256
state_feature: slip
hindsight: 1.0
curve_points: 1
eval_episodes: 50
train_layout_episodes: 0
eval_max_steps: 600
num_envs: 6
device: auto
threads: 1
progress: false
out: runs/bench-quick
levels:
- easy
seeds:
- 0
- 1
- 2
methods:
- lspe
- no_bonus
- lspe_flat
- gcbc
references:
- oracle
- greedy
data_minutes: []
data_methods:
- lspe
- no_bonus
extra_seeds: []
extra_methods:
- lspe
- no_bonus
workers: 2
