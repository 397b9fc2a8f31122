"""One synthetic 60-frame sequence (320x240: ORB finds too few keypoints at 160x120) shared by the SLAM tests."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def sequence(tmp_path_factory):
    from planesegnet.synth.sequence import generate_sequence

    return generate_sequence(tmp_path_factory.mktemp("slam") / "seq", count=60, seed=0, width=320, height=240,
                             progress=False)
