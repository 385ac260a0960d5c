"""CMU clip names: ASF/AMC (subjects 01-03) and BVH (05-09) found by name, and the database's clips."""

from __future__ import annotations

import pytest

from depthpose.body import load_body_model
from depthpose.motion.files import cmu_clip_file, cmu_clip_names, load_motion, resolve_motion_file
from depthpose.tracker.database_build import EVALUATION_CLIPS, database_clips


def test_both_folders_are_found_by_name(data_dir):
    names = cmu_clip_names(data_dir)
    assert "01_01" in names and "05_01" in names and "09_12" in names
    assert len([n for n in names if n.split("_")[0] in ("05", "06", "07", "08", "09")]) == 70
    assert cmu_clip_file("02_05", data_dir).name == "02_05.amc"
    assert cmu_clip_file("06_13", data_dir) == data_dir / "cmu-bvh" / "06" / "06_13.bvh"
    motion, skeleton = resolve_motion_file("07_03", data_dir)
    assert motion.suffix == ".bvh" and skeleton is None
    with pytest.raises(FileNotFoundError, match="no CMU clip '04_01'"):
        cmu_clip_file("04_01", data_dir)


def test_the_default_database_takes_the_bvh_clips_too(data_dir):
    clips = database_clips(data_dir)
    assert "05_01" in clips and "09_12" in clips and "01_02" in clips
    assert not set(EVALUATION_CLIPS) & set(clips)
    body = load_body_model(data_dir)
    motion = load_motion("05_01", body.rest_joints, data_dir=data_dir, fps=30.0)
    assert motion.n_frames > 100 and motion.fps == 30.0
