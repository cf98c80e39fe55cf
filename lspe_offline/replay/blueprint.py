"""The layout a replay opens with: what the robot saw and where it was on the left, what the
model believed in the middle, the numbers over time on the right.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from lspe_offline.replay import rerun_log as ent


def replay_blueprint(*, with_model: bool, with_policy: bool, timeline: str = ent.FRAME_TIMELINE
                     ) -> rrb.Blueprint:
    """Camera and map always; the latent views and model series only when a checkpoint was given."""
    left = rrb.Vertical(
        rrb.Spatial2DView(name="camera", origin=ent.CAMERA),
        rrb.Spatial2DView(name="map (top-down)", origin="map"),
        row_shares=[1, 1],
    )
    command_name = "command: recorded vs policy" if with_policy else "command (recorded)"
    series = [
        rrb.TimeSeriesView(name=f"{command_name}: vx m/s", origin=ent.COMMAND_VX),
        rrb.TimeSeriesView(name=f"{command_name}: wz rad/s", origin=ent.COMMAND_WZ),
    ]
    if with_model:
        series = [
            rrb.TimeSeriesView(name="exploration reward F_t", origin=ent.REWARD_EXPLORATION),
            rrb.TimeSeriesView(name="predictive uncertainty tr(Σ_t)", origin=ent.UNCERTAINTY),
            rrb.TimeSeriesView(name="task reward", origin=ent.REWARD_TASK),
            *series,
        ]
    right = rrb.Vertical(*series)
    if not with_model:
        return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[1, 1]),
                             rrb.TimePanel(timeline=timeline), collapse_panels=False)
    latent = rrb.Tabs(
        rrb.Spatial3DView(name="future-aware latent u_t (PCA)", origin=ent.LATENT_U),
        rrb.Spatial3DView(name="D-SPN foresight z_t+k (PCA)", origin=ent.LATENT_Z),
    )
    return rrb.Blueprint(rrb.Horizontal(left, latent, right, column_shares=[1, 1.4, 1]),
                         rrb.TimePanel(timeline=timeline), collapse_panels=False)
