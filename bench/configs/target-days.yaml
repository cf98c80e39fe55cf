# The deployment day is not the recording's (issue #22): the target protocol on the Go2's odometry
# (target.yaml), with every recorded run a day of its own (--appearance varied: light within
# MiniWorld's randomisation range, boxes slid along their walls, people walking by, camera gain noise
# and blur) and every row evaluated twice on the same 50 new start/goal pairs: on the same day (the
# building as its layout has it, the default light, nobody about) and on a changed one (light darker or
# brighter than every recorded day, boxes moved, people walking who are obstacles, JPEG).
# Rows: LSPE (5 seeds), LSPE w/o ERF, no bonus (MICo's encoder) and LSPE with a pixel-thumbnail place
# bank, each with its changed-day twin (the same policy, another day); oracle and greedy on the same day.
# lspe-offline benchmark --config bench/configs/target-days.yaml
out: runs/bench-target-days
protocol: target
learner: graph
odometry: go2
odometry_origin: run
appearance: varied
image_norm: per_image
augment_color: 0.3
# Places recognised by a small network over the frame, trained on the learned map's own cross-run
# matches with frames made to look like other days (place_descriptor cnn, lspe_offline/policy/place_head.py),
# so that a place seen on two days is one place; the pixel-bank rows keep their thumbnails. The runs
# before 2026-12-24 used `learned` (the head over z and thumbnails): README, issue #22.
place_descriptor: cnn
# The tracker restarts onto where the last 240 steps' best matches agree, each carried by dead
# reckoning (2 votes a step; train-policy --track-window 240 --track-votes 2). Since 2026-12-24:
# README, issue #22 (+1.9 points over the 30 building-days, hard +5.2).
track_window: 240
track_votes: 2
# A pose that puts the goal more than 1 m from every cell of the map is wrong: the window's votes that
# put it on the map come first (evaluate --tracker '{"goal_margin": 1.0}'; planner docstring, *Goal
# margin*). Since 2026-12-24, session 21.
track_goal_margin: 1.0
levels: [easy, medium, hard]
seeds: [0, 1, 2]
methods: [lspe, lspe_changed, lspe_wo_erf, lspe_wo_erf_changed, no_bonus, no_bonus_changed, pixel_bank,
          pixel_bank_changed]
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
# The rows the acceptance rests on get seeds 3 and 4 too (5 in all).
extra_seeds: [3, 4]
extra_methods: [lspe, lspe_changed]
workers: 2
