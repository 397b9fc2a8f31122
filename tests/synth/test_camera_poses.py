"""The synthetic camera's pose distributions: level room views, and the steeper, rolled views of a hand-held camera."""
import numpy as np
import pytest

from planesegnet.synth.layout import build_scene, sample_camera_pose


def _pitch_roll(rot: np.ndarray) -> tuple[float, float]:
    """world-from-camera (OpenCV axes: x right, y down, z forward; world z up) -> (pitch, roll) in degrees"""
    forward, right = rot[:, 2], rot[:, 0]
    pitch = np.degrees(np.arcsin(np.clip(forward[2], -1, 1)))
    # roll: how far the image's x axis leaves the horizontal, measured in the plane normal to the view
    level = np.cross(forward, [0.0, 0.0, 1.0])
    level /= np.linalg.norm(level)
    roll = np.degrees(np.arctan2(np.dot(np.cross(level, right), forward), np.dot(level, right)))
    return float(pitch), float(roll)


@pytest.fixture(scope="module")
def poses():
    out = {"room": [], "handheld": []}
    for seed in range(12):
        rng = np.random.default_rng(seed)
        _, room, targets = build_scene(rng)
        for kind in out:
            draw = np.random.default_rng([seed, len(kind)])
            for _ in range(25):
                pos, rot = sample_camera_pose(draw, room, targets, kind)
                assert np.allclose(rot.T @ rot, np.eye(3), atol=1e-9) and np.linalg.det(rot) == pytest.approx(1.0)
                assert room.occupancy is not None and pos[2] < room.ceiling_at(*pos[:2])
                out[kind].append(_pitch_roll(rot))
    return {k: np.array(v) for k, v in out.items()}


def test_room_views_are_level(poses):
    pitch, roll = poses["room"].T
    assert pitch.min() >= -34.5 and pitch.max() <= 17.5
    assert np.mean(np.abs(roll) > 10) < 0.2 and np.abs(roll).max() <= 26.0


def test_handheld_views_look_down_and_roll(poses):
    pitch, roll = poses["handheld"].T
    assert pitch.min() >= -57.5 and pitch.max() <= 17.5
    assert np.mean(pitch < -34.5) > 0.15  # views no room camera gives
    assert np.mean(pitch < -26) > np.mean(poses["room"][:, 0] < -26) + 0.15
    # half the views rolled by N(0, 20°): 0.5 · P(|N| > 10°) = 0.31
    assert 0.2 < np.mean(np.abs(roll) > 10) < 0.45 and np.abs(roll).max() <= 57.5


def test_unknown_pose_distribution_is_refused():
    rng = np.random.default_rng(0)
    _, room, targets = build_scene(rng)
    with pytest.raises(ValueError, match="handheld"):
        sample_camera_pose(rng, room, targets, "drone")
