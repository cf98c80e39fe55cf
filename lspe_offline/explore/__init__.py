"""Exploration: the robot records its own building, driven by LSPE's exploration reward (issue #24).

``lspe-offline explore --checkpoint PRETRAIN --building BAG --minutes M --out FOLDER`` sets the
simulated Go2 down in the building a bag was recorded in (``--building``, read like ``evaluate
--layouts-of``; or ``--level`` and ``--layout-seed``) and lets it drive itself for ``M`` minutes of
robot time, in runs of ``--run-seconds`` (240), one ordinary simulator bag per run in ``FOLDER``
(``run_0000.mcap``, ...: the topics, messages and odometry model of ``simulate``, so ``convert``,
``pretrain`` and ``train-policy`` take them unchanged; each run's start marker names its
``driver``). A second call with the same ``--out`` appends runs up to the new ``--minutes``, never
rewriting a finished bag; ``--collision-budget N`` ends a run after N bumps and counts an operator's
help (the robot is turned about where it got stuck, and a new run starts there); Ctrl-C closes the
current run cleanly (its bag stays valid) and keeps every run finished so far.

**Drivers** (``--driver``, :mod:`~lspe_offline.explore.drivers`). ``erf``, ``rnd`` and ``icm`` are one
frontier driver with three bonuses (:mod:`~lspe_offline.explore.bonus`): in the run's own odometry
frame it keeps a grid of visited cells (``--cell``), each carrying the mean bonus of the
transitions that ended there; every ``--replan-seconds`` (or on arriving, or after a bump) it picks
an unvisited cell beside a visited one, scored by the normalised bonus around it
(``--bonus-weight``), its unvisited neighbours (``--open-weight``), the path to it over visited
cells (``--distance-weight`` per metre) and the turn toward it (``--turn-weight``: turning in place
costs time, and without this term coverage fell by a third), drives there, and after a bump backs off, turns and marks
the cell ahead as blocked. ``erf`` scores each control step's transition with the ERF of a frozen
checkpoint, F = ⟨Δ_t, z⟩² · zᵀΣ_t z (Eq. 8–10; ``--direction expected``, the default, Eq. 11's
closed form): high where the latent moves and the D-SPN is unsure, i.e. where the pretraining data
was thin. ``rnd`` and ``icm`` train their networks online on what the robot sees. Sharing the
driver isolates the bonus in a comparison. ``random`` is the recording operator's random walk
without its map; ``noisynet`` seeks goals drawn a few metres away, with a trained ``--policy`` under
NoisyNet-style weight noise (``--noise-sigma``), or without one a turn-then-drive controller with
Ornstein-Uhlenbeck action noise. ``erf-map`` is the ERF frontier driver carried between the places of
a graph ``--policy``'s map (the short recording's) by that policy: travel to a cell at the map's edge
scored by the ERF measured near it and this session's visits, explore there, travel on
(:class:`~lspe_offline.explore.drivers.MapFrontierDriver`); ``erf-tour`` is the same driver that mostly
travels (10 s of exploring at a place, far places preferred), so that its runs cross doors as an
operator's goal runs do; ``erf-thin`` is ``erf-tour`` sent to the places where the recording (the
map's frames and this call's steps) is thinnest; ``erf-route`` drives the map's routes end to end;
``erf-doors`` goes from one of the map's bottlenecks (its doors) to the next, the least passed
first; ``erf-steer`` is ``erf-doors`` steered along the map's paths on the tracker's pose rather than
by the policy's actor; ``erf-rehearse`` drives ``erf-doors`` through each door and then back and forth
along its own odometry track twice; ``erf-reach`` is ``erf-doors`` that scores a door down each time a
travel to it fails, so that it leaves the doors its policy cannot drive through. A driver reads only
odometry, the camera frame, the body velocity and its bump sensing, never the true pose; ground truth
is for measuring coverage (``bench/explore_coverage.py``). Every random choice derives from
``--seed`` and the run's number.
"""

from lspe_offline.explore.session import ExploreConfig, ExploreResult, explore

__all__ = ["ExploreConfig", "ExploreResult", "explore"]
