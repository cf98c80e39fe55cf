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

Measured (``bench/mapping.py``, this 2-core CPU; bench/results/mapping-2026-12-18),
odometry from the simulator's Go2 model (:mod:`lspe_offline.sim.odometry`): a
converted simulator bag (easy, one building, 30 runs, 9,550 frames) with that
drift applied to each run's truth and 16x16 pixel thumbnails standing in for z
(the README: they localise about as well): 2.8–3.0 s to build, ATE RMSE 0.25 m
(median 0.18 m) with odometry restarting every run (29 of 30 runs joined; raw
odometry 6.9 m, one alignment), 0.21 m with one session frame (raw 0.58 m).
Synthetic 10,000 frames (runs wandering a few metres of a 10 x 8 m floor, one
pair of look-alike places): 1.6–1.9 s, ATE 0.18 m restarting (28 of 30 runs
joined), 0.10 m in a session frame (raw 0.37 m). tests/mapping: exact odometry
comes back within 5 mm with ``odometry="exact"``; with the drifting noise model
closures would bend it by up to 0.45 m. Not yet measured with a trained
encoder's z.
"""

from lspe_offline.mapping.plot import plot_map
from lspe_offline.mapping.pose_graph import MapConfig, RecordingMap, build_map
from lspe_offline.mapping.trajectory_error import trajectory_error

__all__ = ["MapConfig", "RecordingMap", "build_map", "plot_map", "trajectory_error"]
