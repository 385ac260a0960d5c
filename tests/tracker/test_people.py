"""People in a depth frame (depthpose.tracker.people): simulated scenes of 1-4 people (apart,
touching, one behind another), furniture that is no person, and the real Kinect frame of five."""

from __future__ import annotations

import numpy as np
import pytest

from depthpose.camera import camera_preset
from depthpose.datasets.pcd import pcd_to_recording, read_pcd
from depthpose.paths import resolve_data_dir
from depthpose.sim.render import render_depth
from depthpose.sim.scene import Scene, box_mesh, merge_meshes, stand_in_body
from depthpose.tracker.floor import estimate_floor
from depthpose.tracker.people import person_readings, segment_people

CAMERA = camera_preset("kinect-half")
SCENE = Scene(floor_y=-1.0, wall_z=6.5)
FIVE_PEOPLE = resolve_data_dir() / "pcl-people" / "five_people.pcd"


def person(x: float, z: float, height: float = 1.75):
    vertices, faces = stand_in_body(distance_m=z, floor_y=SCENE.floor_y, height_m=height)
    return vertices + [x, 0.0, 0.0], faces


def frame(*meshes):
    """(depth, background) uint16 mm of the meshes in the simulator's room."""
    vertices, faces = merge_meshes(meshes)
    depth = SCENE.compose(render_depth(vertices, faces, CAMERA), CAMERA)
    room = SCENE.background_depth(CAMERA)

    def mm(m):
        return np.where(np.isfinite(m), np.round(m * 1000), 0).astype(np.uint16)

    return mm(depth), mm(room)


def found(*meshes, use_background: bool = False):
    depth, background = frame(*meshes)
    floor = estimate_floor(background, CAMERA)
    return segment_people(depth, CAMERA, floor=floor, background_mm=background if use_background else None)


@pytest.mark.parametrize(
    ("where", "expected"),
    [
        ([(0.0, 3.0)], 1),
        ([(-0.6, 3.0), (0.6, 3.2)], 2),  # apart
        ([(-0.9, 3.4), (-0.3, 2.6), (0.4, 3.0), (1.0, 3.6)], 4),
    ],
)
def test_people_standing_apart_are_each_found_nearest_first(where, expected):
    people = found(*(person(x, z) for x, z in where))
    assert len(people) == expected
    distances = [float(np.linalg.norm(p.centroid)) for p in people]
    assert distances == sorted(distances)
    for p in people:
        assert 1.5 < p.height_m < 1.9 and p.width_m < 0.75
    # each where a person stands: the centroids' X within 0.1 m of the placements
    xs = sorted(float(p.centroid[0]) for p in people)
    assert np.allclose(xs, sorted(x for x, _ in where), atol=0.1), xs


def test_two_people_touching_side_by_side_are_two():
    """Shoulder to shoulder at the same distance: one region in the image, split in two."""
    people = found(person(-0.26, 3.0), person(0.26, 3.0, height=1.65))
    assert len(people) == 2
    assert not (people[0].mask & people[1].mask).any()
    xs = sorted(float(p.centroid[0]) for p in people)
    assert xs[0] < -0.1 and xs[1] > 0.1


def test_a_person_partly_hidden_by_another_stays_one_person():
    """One behind the other, the front one hiding half of the one behind (the torso's side, an
    arm, a leg): what is seen of the person behind, cut in pieces, is one person."""
    people = found(person(0.0, 2.4), person(0.3, 3.6, height=1.85))
    assert len(people) == 2
    front, behind = people
    assert 1.6 < behind.height_m < 2.0 and abs(float(behind.centroid[0]) - 0.3) < 0.2
    cols = np.nonzero(behind.mask)[1]
    front_cols = np.nonzero(front.mask)[1]
    assert cols.max() + 3 >= front_cols.min()  # it disappears behind the one in front (to its left: +X)
    assert behind.n_points < 0.6 * front.n_points * (3.6 / 2.4) ** -2


def test_furniture_is_no_person():
    table = box_mesh([0.5, SCENE.floor_y + 0.375, 3.0], [1.2, 0.75, 0.8])
    chair = merge_meshes(
        [
            box_mesh([-0.8, SCENE.floor_y + 0.225, 2.8], [0.45, 0.45, 0.45]),
            box_mesh([-0.8, SCENE.floor_y + 0.7, 3.0], [0.45, 0.5, 0.05]),
        ]
    )
    assert found(table, chair) == []
    shelf = box_mesh([1.4, SCENE.floor_y + 1.4, 3.5], [0.8, 0.4, 0.3])  # up on the wall, off the floor
    people = found(table, chair, shelf, person(-0.2, 3.6))
    assert len(people) == 1 and abs(float(people[0].centroid[0]) + 0.2) < 0.15
    assert len(found(table, person(-0.2, 3.6), use_background=True)) == 1  # with the empty room too
    door = box_mesh([0.0, SCENE.floor_y + 1.0, 2.5], [0.9, 2.0, 0.04])  # a door's height and width, flat
    panel = box_mesh([0.0, SCENE.floor_y + 1.1, 2.3], [1.6, 2.2, 0.1])  # a screen wider than anyone
    assert found(door) == [] and found(panel) == []


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="uint16"):
        segment_people(np.zeros(CAMERA.shape, np.float32), CAMERA)


@pytest.mark.skipif(not FIVE_PEOPLE.is_file(), reason="reference data directory absent")
def test_the_real_frame_of_five_people_gives_five():
    """PCL's five_people.pcd (real Kinect v1, the office kept, no background frame; two pairs
    touching): the floor from the frame itself, five people, each 1.4-1.7 m of them seen (feet
    cut by the image for the nearest), none overlapping, at 1.8-2.8 m."""
    rec = pcd_to_recording(read_pcd(FIVE_PEOPLE))
    depth = rec.depth[0]
    floor = estimate_floor(depth, rec.intrinsics)
    people = segment_people(depth, rec.intrinsics, floor=floor)
    assert len(people) == 5
    total = np.sum([p.mask.astype(int) for p in people], axis=0)
    assert total.max() == 1
    for p in people:
        assert 1.4 < p.height_m < 1.75 and 0.35 < p.width_m < 0.6 and 1.8 < p.centroid[2] < 2.85
    assert sorted(round(float(p.centroid[0]), 1) for p in people) == pytest.approx([-0.7, -0.5, 0.0, 0.6, 0.9], abs=0.1)


def test_person_only_keeps_the_kth_nearest_person_of_every_frame():
    from depthpose.recording import Recording
    from depthpose.tracker.people import person_only

    depth, background = frame(person(-0.6, 2.6), person(0.6, 3.4))
    recording = Recording(
        depth=np.stack([depth, depth]), timestamps=np.array([0.0, 1 / 30]), intrinsics=CAMERA, background=background
    )
    near, far, none = (person_only(recording, k) for k in (0, 1, 2))
    for k, rec in ((0, near), (1, far)):
        kept = rec.depth[0] > 0
        assert kept.sum() > 1000 and (rec.depth[0][kept] == depth[kept]).all() and rec.meta["person"] == k
        cols = np.nonzero(kept)[1]
        assert (cols.mean() > CAMERA.cx) == (k == 0)  # the near one stands at -0.6 m: the image's right
    assert not (near.depth[0] > 0)[far.depth[0] > 0].any()
    assert not none.depth.any()  # fewer people than asked for: empty frames
    with pytest.raises(ValueError, match="index"):
        person_only(recording, -1)


@pytest.mark.skipif(not FIVE_PEOPLE.is_file(), reason="reference data directory absent")
def test_track_follows_the_two_nearest_of_the_five_people(tmp_path, data_dir):
    """`depthpose track five.npz --person K`: the skeleton of the K-th nearest person on their body
    (looked at: upright, arms along the sides, for the nearest two)."""
    import json

    from depthpose.cli import main

    rec_path = tmp_path / "five.npz"
    assert main(["import", "pcd", str(FIVE_PEOPLE), "--out", str(rec_path)]) == 0
    rec = pcd_to_recording(read_pcd(FIVE_PEOPLE))
    people = segment_people(rec.depth[0], rec.intrinsics, floor=estimate_floor(rec.depth[0], rec.intrinsics))
    for k in (0, 1):
        out = tmp_path / f"p{k}.json"
        assert main(["--data", str(data_dir), "track", str(rec_path), "--person", str(k), "--out", str(out)]) == 0
        joints = np.array(json.loads(out.read_text())["frames"][0]["joints"], dtype=float)
        uv = np.rint(rec.intrinsics.project(joints)).astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (uv[:, 1] < 480)
        on = np.zeros(20, bool)
        on[inside] = people[k].mask[uv[inside, 1], uv[inside, 0]]
        assert on.sum() >= 16, (k, on)  # the others cut by the image's bottom or on the silhouette's edge
    assert (
        main(["--data", str(data_dir), "track", str(rec_path), "--person", "-1", "--out", str(tmp_path / "x.json")])
        == 1
    )


def test_a_person_with_the_arms_spread_is_one_person_and_two_touching_are_two(data_dir):
    """The first frame of CMU 03_02 (arms spread, 1.3 m wide: wider than anyone stands) is one
    person: a split would cut through the head, where the top does not dip (it was split in two
    before, and tracked 24 mm worse); two stand-ins shoulder to shoulder are two (their heads
    stand above where they touch)."""
    from depthpose.body import load_body_model
    from depthpose.motion.files import load_motion
    from depthpose.sim.simulate import Placement, place_motion

    body = load_body_model(data_dir, "base")
    motion = load_motion("03_02", body.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 0.5)
    root, rotations = place_motion(motion, body, SCENE, Placement(3.2))
    (one,) = found((body.skin(root[0], rotations[0]), body.triangles))
    assert one.width_m > 1.1  # arms spread
    assert len(found(person(-0.22, 3.0), person(0.22, 3.0))) == 2


def test_a_persons_readings_are_the_frame_without_the_others():
    depth, background = frame(person(-0.6, 3.0), person(0.6, 3.6))
    floor = estimate_floor(background, CAMERA)
    near, far = segment_people(depth, CAMERA, floor=floor)
    readings = person_readings(depth, [near, far], 0)
    assert (readings[far.mask] == 0).all()  # the other person is gone ...
    assert (readings[near.mask] == depth[near.mask]).all()  # ... this one whole ...
    soles = (depth > 0) & ~near.mask & ~far.mask & (readings > 0)
    assert soles.any() and (np.abs(readings[soles].astype(int) - int(np.median(depth[near.mask]))) < 1000).all()
    assert not ((readings > 0) & (depth > 5000)).any()  # ... and the room far behind them too
    assert person_readings(depth, [near], 0) is depth  # alone: the whole frame, as for one person
