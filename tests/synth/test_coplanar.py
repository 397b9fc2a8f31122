"""Coplanar faces that touch in the image as one instance (planesegnet.synth.coplanar, --merge-coplanar)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from planesegnet.synth import generate_dataset, render_scene
from planesegnet.synth.coplanar import default_gap_px, merge_coplanar_surfaces, touching_pairs


def _plane(angle_deg=0.0, d=2.0):
    a = math.radians(angle_deg)
    return [math.sin(a), 0.0, -math.cos(a), d]


def _scene():
    """Surfaces 0 | gap of surface 2 (1 px) | 1, all in a row; 3 coplanar with 0 but 6 px away; 4 and 5 touch 0
    but are tilted by 10 degrees / 2 cm farther."""
    surf = np.full((20, 40), -1)
    surf[2:10, 2:10] = 0
    surf[2:10, 10] = 2
    surf[2:10, 11:18] = 1
    surf[2:10, 24:30] = 3
    surf[10:14, 2:10] = 4
    surf[0:2, 2:10] = 5
    planes = np.array([_plane(), _plane(), _plane(0.0, 2.05), _plane(), _plane(10.0), _plane(0.0, 2.02)])
    return surf, planes


def test_coplanar_faces_across_a_narrow_gap_merge_and_nothing_else_does():
    surf, planes = _scene()
    g = merge_coplanar_surfaces(surf, planes, gap_px=1)
    assert g[0] == g[1] == 0
    assert len({g[0], g[2], g[3], g[4], g[5]}) == 5  # another plane, too far, tilted, 2 cm off: all kept apart
    # without the one-pixel gap bridged, 0 and 1 stay apart
    assert merge_coplanar_surfaces(surf, planes, gap_px=0)[1] == 1
    # a tolerance wide enough to take surface 5 in (2 cm) merges it too
    assert merge_coplanar_surfaces(surf, planes, gap_px=1, offset_m=0.025)[5] == 0


def test_touching_pairs_counts_diagonal_neighbours_once():
    surf = np.full((4, 4), -1)
    surf[0, 0], surf[1, 1], surf[3, 3] = 0, 1, 2
    assert touching_pairs(surf, 0).tolist() == [[0, 1]]
    assert touching_pairs(surf, 1).tolist() == [[0, 1], [1, 2]]
    with pytest.raises(ValueError):
        touching_pairs(surf, -1)


def test_default_gap_scales_with_width():
    assert default_gap_px(640) == 2 and default_gap_px(320) == 1 and default_gap_px(64) == 1


def test_merged_frames_coarsen_the_face_instances():
    merged_any = False
    for seed in range(3, 9):
        a = render_scene(seed, 320, 240)
        b = render_scene(seed, 320, 240, merge_coplanar=True)
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
        sizes = np.bincount(a.labels.ravel(), minlength=len(a.planes) + 1)
        for k in range(1, len(a.planes) + 1):
            inside = np.unique(b.labels[a.labels == k])
            assert len(inside) == 1 and inside[0] > 0, (seed, k, inside)  # each face lies in one merged instance
        for j in range(1, len(b.planes) + 1):
            faces = np.unique(a.labels[b.labels == j])
            faces = faces[faces > 0]
            if len(faces) >= 2:
                merged_any = True
                biggest = faces[np.argmax(sizes[faces])]  # its plane is the plane of its biggest face
                assert np.allclose(b.planes[j - 1], a.planes[biggest - 1])
    assert merged_any  # seeds 3-8 hold rows of cabinet doors and drawer fronts


def test_generate_dataset_records_the_convention(tmp_path):
    generate_dataset(tmp_path / "m", count=1, seed=0, width=64, height=48, progress=False, merge_coplanar=True)
    info = json.loads((tmp_path / "m" / "annotations.json").read_text())["info"]
    assert info["merge_coplanar"] == {"angle_deg": 2.0, "offset_m": 0.01, "gap_px": 1}
    generate_dataset(tmp_path / "p", count=1, seed=0, width=64, height=48, progress=False)
    assert "merge_coplanar" not in json.loads((tmp_path / "p" / "annotations.json").read_text())["info"]
