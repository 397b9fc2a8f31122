"""Merging map planes that turn out to be one surface: the geometric test, the map's bookkeeping and the graph's
plane-equality factor, on hand-made planes."""
import numpy as np

from planesegnet.slam.backend import BackendParams, GraphBackend
from planesegnet.slam.map import MergeParams, PlaneMap, coplanar_adjacent

WALL = np.array([0.0, 0.0, -1.0, 3.0])  # z = 3


def _patch(x0, x1, z=3.0, tilt=0.0, noise=0.0, seed=0):
    """Points of a wall patch x in [x0, x1), y in [0, 1) on a 2 cm grid at depth z (+ tilt·x, + noise)."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(x0, x1, 0.02), np.arange(0.0, 1.0, 0.02))
    x, y = x.ravel(), y.ravel()
    return np.stack([x, y, z + tilt * x + rng.normal(0, noise, x.size)], 1)


def _plane_of(points):
    c = points.mean(0)
    n = np.linalg.svd(points - c)[2][2]
    n = n if n[2] < 0 else -n  # facing the cameras at the origin, like WALL
    return np.r_[n, -n @ c]


def _map_with(*patches):
    m = PlaneMap(0.02)
    lms = []
    for k, pts in enumerate(patches):
        lm = m.new_plane(_plane_of(pts))
        m.add_points(lm, k, np.eye(4), pts, np.full((len(pts), 3), 100, np.uint8))
        lm.observations = 3
        lms.append(lm)
    return m, lms


def test_coplanar_adjacent_accepts_one_wall_in_two_pieces_only():
    p = MergeParams()
    left, right = _patch(0.0, 1.0, noise=0.003), _patch(1.0, 2.0, noise=0.003, seed=1)
    _, (a, b) = _map_with(left, right)
    assert coplanar_adjacent(a, b, p) and coplanar_adjacent(b, a, p)
    # the same two pieces 30 cm apart on one plane (two drawer fronts): coplanar, not touching
    _, (a, b) = _map_with(left, _patch(1.3, 2.3))
    assert not coplanar_adjacent(a, b, p)
    # touching but 5 cm in front of the wall (a door ajar, a poster board): 5 cm is 5x max_offset_m
    _, (a, b) = _map_with(left, _patch(1.0, 2.0, z=2.95))
    assert not coplanar_adjacent(a, b, p)
    # touching at an edge but 10 degrees apart (a wall and a door at an angle)
    _, (a, b) = _map_with(left, _patch(1.0, 2.0, z=3.0 - np.tan(np.radians(10)), tilt=np.tan(np.radians(10))))
    assert not coplanar_adjacent(a, b, p)


def test_merge_moves_points_chunks_and_observations_to_the_older_plane():
    m, (a, b) = _map_with(_patch(0.0, 1.0), _patch(1.0, 2.0))
    n_a, n_b = len(a.points), len(b.points)
    m.merge(a, b)
    assert m.planes == [a] and m.merged == {b.id: a.id} and m.resolve(b) is a
    assert len(a.points) == n_a + n_b and set(a.chunks) == {0, 1} and a.observations == 6
    # a later merge of a into a third plane carries b along
    c = m.new_plane(WALL)
    m.add_points(c, 2, np.eye(4), _patch(2.0, 3.0), np.full((2500, 3), 100, np.uint8))
    m.merge(c, a)
    assert m.merged == {b.id: c.id, a.id: c.id} and m.resolve(b) is c


def test_plane_equality_factor_makes_two_landmarks_one_plane():
    """Two keyframes (fixed), each seeing the wall as a landmark of its own with opposite 2 cm offset errors in
    the initial values: with the equality factor both become the same plane, the observations' average."""
    b = GraphBackend(BackendParams(relinearize_threshold=1e-9))
    for k in (0, 1):
        b.add_keyframe(k, np.eye(4), prior="fixed")
    b.add_plane(0, WALL + [0, 0, 0, 0.02])
    b.add_plane(1, WALL - [0, 0, 0, 0.02])
    b.add_plane_observation(0, 0, WALL + [0, 0, 0, 0.01], [0.01, 0.01, 0.01])
    b.add_plane_observation(1, 1, WALL - [0, 0, 0, 0.01], [0.01, 0.01, 0.01])
    b.update()
    apart = abs(b.plane(0)[3] - b.plane(1)[3])
    b.add_plane_equality(0, 1)
    for _ in range(3):
        b.update()
    # without the factor each landmark follows its own observation (2 cm apart); with it they meet at the mean
    # (3.00 m) to within the factor's 1 mm sigma against the observations' 1 cm
    assert apart > 0.015
    np.testing.assert_allclose(b.plane(0), b.plane(1), atol=2e-4)
    assert abs(b.plane(0)[3] - 3.0) < 1e-3


def test_planes_of_different_segments_are_never_merged():
    """PlanarSLAM._merge_planes on one wall in two pieces, first from two tracking segments, then from one: a
    segment after a re-initialisation starts at a guessed pose, and gluing its planes to the older map moved a
    whole tum_fr1_rpy segment by 58 cm, so only planes of one segment merge."""
    from planesegnet.slam.core import PlanarSLAM

    slam = PlanarSLAM()
    slam.backend.add_keyframe(0, np.eye(4), prior="fixed")
    lms = []
    for segment, pts in ((0, _patch(0.0, 1.0)), (1, _patch(1.0, 2.0))):
        lm = slam.map.new_plane(_plane_of(pts), segment)
        slam.map.add_points(lm, 0, np.eye(4), pts, np.full((len(pts), 3), 100, np.uint8))
        slam.backend.add_plane(lm.id, lm.plane)
        slam.backend.add_plane_observation(0, lm.id, lm.plane, [0.01, 0.01, 0.01])
        lms.append(lm)
    slam.backend.update()
    slam.segment = 1
    assert slam._merge_planes([lms[1], None]) == [lms[1], None] and slam.map.merged == {}
    lms[0].segment = 1  # the same pieces, both of the current segment
    assert slam._merge_planes([lms[1], None]) == [lms[0], None] and slam.map.merged == {lms[1].id: lms[0].id}
    assert slam.map.planes == [lms[0]]
