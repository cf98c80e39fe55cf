"""The map of a recording: drifting odometry and image descriptors in one consistent frame.

A real Go2's odometry drifts (a few % of distance, a gyro bias that turns the
heading even standing still, per-step noise) and restarts at (0, 0, 0) at every
power-up, so runs recorded in one building may share no frame. :func:`build_map`
turns the dataset's ``observation.pose`` and the planner's descriptors (the
trunk latent z standardised per dimension, unit rows) into one map frame:

- *Pose graph* (GTSAM ``Pose2``, Levenberg–Marquardt): a node every 5 frames,
  each run's odometry as between-factors; in a shared (session) odometry frame
  consecutive runs are linked by a looser factor across the gap.
- *Loop closures* from place recognition on the descriptors: cosine similarity
  averaged along ±1 neighbouring place of both runs (SeqSLAM's diagonal),
  mutual nearest neighbours per run, identity relative pose.
- *Consensus before optimisation*: runs are joined by the alignment most
  distinct places agree on (RANSAC), group against group; a run that cannot
  be joined is left out of the map and reported, never merged blindly.
- *Robust kernel* (Cauchy) on the closures, then a second solve with the
  closures whose whitened residual stayed under 3.
- :func:`trajectory_error`: ATE / RPE against the truth with ``evo``;
  :func:`plot_map`: the optimised runs coloured by run, closures drawn.

Measured (``bench/mapping.py``, this 2-core CPU, synthetic 10,000 frames: 30
runs of 333 frames on a 10 x 8 m floor, 3 % scale error, 2°/min gyro bias,
descriptors a noisy function of the true pose with one pair of look-alike
places): 2.2–2.8 s to build, ATE RMSE 0.17–0.23 m with restarting odometry
(seeds 0–2; raw odometry 4.2 m, one alignment; 29–30 of 30 runs joined) and
0.16 m with one session frame (raw 1.26 m). tests/mapping: exact odometry
comes back within 5 mm with ``odometry="exact"``; with the drifting noise model
closures would bend it by up to 0.45 m. On a converted simulator bag (easy,
one building, 30 runs, 9,550 frames, odometry restarting every run), with 16x16
pixel thumbnails standing in for z (the README: they localise about as well):
auto picked the run frame, 30 of 30 runs joined, 1,706 of 3,003 closures kept,
ATE RMSE 0.21 m (median 0.15 m) against each run's true start composed with its
odometry, in 3.3–4.1 s. Not yet measured with the encoder's z.
"""

from lspe_offline.mapping.plot import plot_map
from lspe_offline.mapping.pose_graph import MapConfig, RecordingMap, build_map
from lspe_offline.mapping.trajectory_error import trajectory_error

__all__ = ["MapConfig", "RecordingMap", "build_map", "plot_map", "trajectory_error"]
