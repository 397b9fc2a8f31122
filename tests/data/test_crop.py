"""Frames cut to a box (``planesegnet.data.crop``) and the depth camera's field of view that ``--crop auto`` finds."""
import numpy as np
import pytest

from planesegnet.data.crop import CroppedReader, crop_frame, depth_field_of_view, parse_box
from planesegnet.data.rgbd import Intrinsics, RGBDFrame, RGBDReader
from planesegnet.errors import InputError


class _Frames(RGBDReader):
    """Frames of a tilted plane; depth 0 on a border (left, top, right, bottom) and in random holes."""

    format = "test"

    def __init__(self, n=6, size=(64, 48), border=(5, 3, 7, 2), holes=0.2):
        super().__init__(".")
        self.names = [f"f{i}" for i in range(n)]
        self.size, self.border, self.holes = size, border, holes
        self.timestamps = [0.5 * i for i in range(n)]

    def load(self, i):
        w, h = self.size
        rng = np.random.default_rng(i)
        v, u = np.mgrid[:h, :w]
        depth = (2.0 + 0.01 * u + 0.02 * v).astype(np.float32)
        depth[rng.random((h, w)) < self.holes] = 0  # dropouts inside, as on shiny or black surfaces
        l, t, r, b = self.border
        depth[:, :l] = 0
        depth[:t] = 0
        depth[:, w - r:] = 0
        depth[h - b:] = 0
        rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        gt = (u // 16 + 1).astype(np.uint16)
        return RGBDFrame(self.names[i], depth, Intrinsics(50.0, 52.0, 31.5, 23.5, w, h), rgb=rgb, gt_labels=gt,
                         pose=np.eye(4), timestamp=self.timestamps[i])


def test_the_field_of_view_is_the_box_with_depth():
    # exact: the border has no depth in any frame, the inside has it in 80 % of its pixels
    assert depth_field_of_view(_Frames()) == (5, 3, 64 - 7, 48 - 2)
    assert depth_field_of_view(_Frames(border=(0, 0, 0, 0))) == (0, 0, 64, 48)


def test_no_depth_in_the_middle_is_an_error():
    with pytest.raises(InputError, match="no depth in the middle"):
        depth_field_of_view(_Frames(holes=1.0))


def test_a_cut_frame_sees_the_same_points():
    frame = _Frames()[2]
    box = (5, 3, 57, 46)
    cut = crop_frame(frame, box)
    assert cut.depth.shape == (43, 52) == cut.rgb.shape[:2] == cut.gt_labels.shape
    assert (cut.intrinsics.width, cut.intrinsics.height) == (52, 43)
    assert cut.rgb_path is None and cut.name == frame.name and np.array_equal(cut.pose, frame.pose)
    assert np.array_equal(cut.rgb, frame.rgb[3:46, 5:57]) and np.array_equal(cut.depth, frame.depth[3:46, 5:57])

    def point(f, u, v):  # back-projection of pixel (u, v) with the frame's own intrinsics
        k, z = f.intrinsics, float(f.depth[v, u])
        return np.array([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z])

    for u, v in [(10, 10), (40, 30), (56, 45)]:
        if frame.depth[v, u] > 0:
            assert np.allclose(point(cut, u - 5, v - 3), point(frame, u, v), rtol=0, atol=1e-12)


def test_cropped_reader_keeps_names_and_times():
    base = _Frames()
    r = CroppedReader(base, (5, 3, 57, 46))
    assert r.names == base.names and r.timestamps == base.timestamps and len(r) == len(base)
    assert r[1].depth.shape == (43, 52)


@pytest.mark.parametrize("bad", ["1,2,3", "a,b,c,d", "5,5,5,9", "-1,0,4,4", [0, 0, 0, 0]])
def test_bad_boxes_are_named(bad):
    with pytest.raises(InputError, match="crop box"):
        parse_box(bad)


def test_a_box_bigger_than_the_frame_is_an_error():
    with pytest.raises(InputError, match="does not fit a 64x48 frame"):
        crop_frame(_Frames()[0], (0, 0, 65, 48))
    assert parse_box("1, 2, 30, 40") == (1, 2, 30, 40) and parse_box("auto") == "auto" and parse_box(None) is None
