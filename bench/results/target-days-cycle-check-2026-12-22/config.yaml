out: /work/bench-runs/target-days-cc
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
- lspe_changed
references:
- oracle
- greedy
data_minutes: []
data_methods:
- lspe
- no_bonus
extra_seeds:
- 3
- 4
extra_methods:
- lspe
- lspe_changed
workers: 2
place_poses: map
map_frame: auto
map_odometry: drifting
map_cycle_check: true
learner: graph
place_descriptor: latent
state_feature: slip
hindsight: 1.0
odometry: go2
odom_scale_error: 0.03
odom_gyro_bias: 2.0
odometry_origin: run
runs: 30
layouts: 6
max_run_seconds: 60.0
success_share: 0.5
num_samples: 8
ddim_steps: 10
protocol: target
image_size: 64
appearance: varied
image_norm: per_image
augment_color: 0.3
pretrain_steps: 600
pretrain_batch_size: 32
beta: 0.01
bonus_steps: 200
policy_steps: 2000
policy_batch_size: 256
curve_points: 1
eval_episodes: 50
train_layout_episodes: 0
eval_max_steps: 900
num_envs: 6
device: auto
threads: 1
progress: true
