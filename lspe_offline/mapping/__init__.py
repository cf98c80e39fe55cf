"""The map of a recording: drifting odometry and image descriptors in one consistent frame.

See :mod:`.pose_graph` for the method, :mod:`.places` for place recognition and
:mod:`.trajectory_error` for how a map is measured against the truth.
"""

from lspe_offline.mapping.plot import plot_map
from lspe_offline.mapping.pose_graph import MapConfig, RecordingMap, build_map
from lspe_offline.mapping.trajectory_error import trajectory_error

__all__ = ["MapConfig", "RecordingMap", "build_map", "plot_map", "trajectory_error"]
