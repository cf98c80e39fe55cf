# target.yaml's robot with one odometry frame for the whole bag (--odometry-origin session: the robot
# stays on between runs and its frame carries on, drifting): LSPE on the pose graph's map, on the raw
# odometry, and the graph on the true pose, 3 levels x 3 seeds.
# lspe-offline benchmark --config bench/configs/target-session.yaml
out: runs/bench-target-go2-session
protocol: target
learner: graph
odometry: go2
odometry_origin: session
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
workers: 2
