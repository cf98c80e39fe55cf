"""bench/explore_rooms.py's door counting, on which the README's reading of the exploration results
rests: a driven path through a door counts once for that door, and a pair's route is charged its
least-crossed door."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import explore_rooms  # noqa: E402

from lspe_offline.sim.layout import generate_layout  # noqa: E402


def test_a_path_through_a_door_counts_for_that_door_and_a_route_for_its_least_crossed_door():
    layout = generate_layout("hard", 0)
    door = layout.doors[0]
    a, b = (np.asarray(layout.rooms[r].center) for r in door.rooms)
    there = layout.shortest_path(a, b)
    dense = np.concatenate([np.linspace(p, q, 50) for p, q in zip(there[:-1], there[1:])])
    back_and_forth = [dense, dense[::-1], dense]
    crossings = explore_rooms.door_passes(layout, back_and_forth)
    key = tuple(sorted(door.rooms))
    assert crossings[key] == 3
    assert sum(crossings.values()) == 3  # no other door
    # A set-down (two paths) is no crossing; staying in a room is none either.
    assert sum(explore_rooms.door_passes(layout, [dense[:20], dense[-20:]]).values()) == 0
    assert explore_rooms.least_crossed(layout, crossings, a, b) == 3
    assert explore_rooms.least_crossed(layout, crossings, a, a + 0.1) is None
    # A route through a second door is charged the less driven one.
    far = next(d for d in layout.doors if door.rooms[1] in d.rooms and d is not door)
    c = np.asarray(layout.rooms[next(r for r in far.rooms if r != door.rooms[1])].center)
    assert explore_rooms.least_crossed(layout, crossings, a, c) == 0


def test_added_crossings_bins_each_door_by_the_short_recordings_crossings_and_counts_the_rest():
    """Door (0, 1): never crossed by either; (1, 2): crossed twice by the short runs, three times more
    by the added ones; (2, 3): six times by the short runs and never again."""
    short = {(0, 1): 0, (1, 2): 2, (2, 3): 6}
    dataset = {(0, 1): 0, (1, 2): 5, (2, 3): 6}
    got = explore_rooms.added_crossings(short, dataset)
    np.testing.assert_array_equal(got, [[1, 0, 1, 0, 1],   # doors: bins 0, 1, 2, 3-4, 5+
                                        [1, 0, 0, 0, 1],   # never crossed by the added runs
                                        [0, 0, 3, 0, 0]])  # the added runs' crossings
