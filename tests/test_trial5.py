"""Defects a fifth new-user trial (a video and expression researcher) found: each test failed
before its fix."""

from __future__ import annotations

import numpy as np

from candidefit.photo.openface import with_video_neutral


def test_a_clip_that_smiles_most_of_the_time_reads_its_smiles_and_parted_lips(model):
    """The video's zero of each AU is a low percentile of its frames (25th), not the median: a
    person smiling with the lips apart on 6 of 10 frames reads AU12 and AU25 present on those 6
    (the median took the smile for neutral and read 0 on every frame)."""
    neutral = np.zeros(model.n_animation_units)
    smile = neutral.copy()
    smile[model.animation_unit_index("FAP59")] = smile[model.animation_unit_index("FAP60")] = 0.05  # corners up
    smile[model.animation_unit_index("AUV11")] = 0.6  # jaw drop: the lips apart
    actions = [neutral] * 4 + [smile] * 6
    out = with_video_neutral(model, [{"success": 1}] * 10, actions)
    assert [r["AU12_c"] for r in out] == [0] * 4 + [1] * 6
    assert [r["AU25_c"] for r in out] == [0] * 4 + [1] * 6
    assert all(r["AU12_r"] == 0.0 and r["AU25_r"] == 0.0 for r in out[:4])
