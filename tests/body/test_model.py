"""The skinned body model (paper Sect. 2) built from the MakeHuman assets."""

import numpy as np
import pytest

from depthpose.body import ACTOR_MESHES, build_body_model, load_body_model, makehuman
from depthpose.geometry import rotvec_to_matrix
from depthpose.kinematics import identity_rotations
from depthpose.skeleton import JOINT_INDEX, N_JOINTS, descendants_mask


@pytest.fixture(scope="module")
def body(data_dir):
    return load_body_model(data_dir, "male1591")


@pytest.fixture(scope="module")
def base_obj(data_dir):
    return makehuman.read_obj(data_dir / "makehuman" / "base.obj")


def _ray_crossings(origin, direction, vertices, triangles):
    """Number of triangles a ray crosses (Möller–Trumbore, vectorised)."""
    v0, v1, v2 = (vertices[triangles[:, k]] for k in range(3))
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - v0
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ direction) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    return int(np.sum(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)))


def test_rest_pose_reproduces_the_rig_joints(body, base_obj):
    """Joints at rest are the centroids of base.obj's joint cubes named by the rig."""
    base = base_obj
    cube = lambda name: base.vertices[base.groups[name]].mean(axis=0)  # noqa: E731
    expected = {
        "HipCenter": cube("joint-pelvis"),
        "ShoulderLeft": cube("joint-l-shoulder"),
        "ElbowRight": cube("joint-r-elbow"),
        "KneeLeft": cube("joint-l-knee"),
        "AnkleRight": cube("joint-r-ankle"),
        "WristLeft": cube("joint-l-hand"),
    }
    positions = body.joint_positions(body.rest_joints[0], identity_rotations())
    for name, where in expected.items():
        np.testing.assert_allclose(positions[JOINT_INDEX[name]], where, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(body.skin(body.rest_joints[0], identity_rotations()), body.rest_vertices, atol=1e-9)


@pytest.mark.parametrize("mesh", ACTOR_MESHES)
def test_fitted_mesh_encloses_the_inner_joints(data_dir, mesh):
    """The proxy, fitted to the base mesh, holds the rig's joints inside its surface
    (unfitted, the .obj sits ~5 cm off and knees and elbows poke out); so does the base
    mesh's own skin."""
    model = load_body_model(data_dir, mesh)
    inner = [
        "HipCenter",
        "Spine",
        "ShoulderCenter",
        "Head",
        "ElbowLeft",
        "ElbowRight",
        "KneeLeft",
        "KneeRight",
        "AnkleLeft",
        "AnkleRight",
        "HipLeft",
        "HipRight",
    ]
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(9, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    for name in inner:
        # The proxies have small openings (eyes, mouth): vote over several rays.
        inside = [
            _ray_crossings(model.rest_joints[JOINT_INDEX[name]], d, model.rest_vertices, model.triangles) % 2 == 1
            for d in directions
        ]
        assert sum(inside) >= 6, f"{mesh}: {name} is outside the mesh ({sum(inside)}/9 rays say inside)"


def test_skinning_weights_sum_to_one_and_every_joint_has_flesh(body):
    assert body.weights.shape == (body.n_vertices, N_JOINTS)
    np.testing.assert_allclose(body.weights.sum(axis=1), 1.0, atol=1e-5)
    assert np.all(body.weights >= 0)
    counts = np.bincount(body.segment, minlength=N_JOINTS)
    assert np.all(counts > 0), counts
    assert body.n_vertices == 1591


def test_the_base_mesh_actor_is_the_closed_skin_of_base_obj(data_dir, base_obj):
    """``base``: the ``body`` face group of base.obj, no helper or joint-cube geometry."""
    model = load_body_model(data_dir, "base")
    skin = base_obj.groups["body"]
    assert model.n_vertices == len(skin) == 13380 and len(model.triangles) == len(base_obj.group_triangles["body"])
    others = np.unique(np.concatenate([v for g, v in base_obj.groups.items() if g != "body"]))
    assert len(others) == len(base_obj.vertices) - len(skin)  # helpers and cubes: the rest
    np.testing.assert_array_equal(model.rest_vertices, base_obj.vertices[skin])
    np.testing.assert_allclose(model.weights.sum(axis=1), 1.0, atol=1e-5)
    assert set(model.segment[model.correspondence_vertices]) == set(range(N_JOINTS))
    # closed: every edge is shared by exactly two triangles (no holes to see into)
    t = model.triangles
    edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    assert set(np.unique(edges, axis=0, return_counts=True)[1]) == {2}
    # every joint inside, hands and feet too: at least 7 mm from the nearest vertex, and (the surface
    # being closed) every ray from it crosses the surface an odd number of times
    rays = np.random.default_rng(1).normal(size=(3, 3))
    for j, name in enumerate(JOINT_INDEX):
        assert np.min(np.linalg.norm(model.rest_vertices - model.rest_joints[j], axis=1)) > 0.007, name
        assert all(
            _ray_crossings(model.rest_joints[j], d / np.linalg.norm(d), model.rest_vertices, model.triangles) % 2 == 1
            for d in rays
        ), name


def test_the_stature_of_an_actor_is_set_in_metres(data_dir, body):
    """Rest statures of the meshes, and an actor scaled to a height after its proportions."""
    assert body.stature == pytest.approx(1.663, abs=0.005)  # the base mesh's default person
    for mesh in ACTOR_MESHES:
        model = load_body_model(data_dir, mesh)
        assert model.stature == pytest.approx(1.66, abs=0.01)
        for height, proportions in ((1.55, {}), (1.95, {"KneeLeft": 1.1, "KneeRight": 1.1, "ElbowLeft": 0.9})):
            actor = model.scaled(proportions or 1.0, height_m=height)
            assert abs(actor.stature - height) < 0.01, (mesh, height)
            np.testing.assert_array_equal(actor.weights, model.weights)
    tall = body.scaled({"KneeLeft": 1.1, "KneeRight": 1.1}, height_m=1.80)
    leg, torso = (JOINT_INDEX["HipLeft"], JOINT_INDEX["KneeLeft"]), (JOINT_INDEX["HipCenter"], JOINT_INDEX["Head"])
    length = lambda m, a, b: np.linalg.norm(m.rest_joints[b] - m.rest_joints[a])  # noqa: E731
    assert length(tall, *leg) / length(tall, *torso) == pytest.approx(1.1 * length(body, *leg) / length(body, *torso))
    assert tall.name == "male1591@1x1.1,1.80m" and body.scaled(height_m=1.6).name == "male1591@1.60m"
    for bad in (0.0, -1.7, float("nan")):
        with pytest.raises(ValueError, match="height_m"):
            body.scaled(height_m=bad)


def test_turning_one_joint_moves_only_the_vertices_that_depend_on_it(body):
    below = descendants_mask()
    root = np.array([0.1, 0.9, 2.0])
    rest = body.skin(root, identity_rotations())
    for name in ("ElbowLeft", "KneeRight", "Head", "WristRight"):
        j = JOINT_INDEX[name]
        rotations = identity_rotations()
        rotations[j] = rotvec_to_matrix(np.array([0.6, 0.2, -0.3]))
        moved = np.linalg.norm(body.skin(root, rotations) - rest, axis=1) > 1e-9
        influenced = body.weights[:, below[j]].sum(axis=1) > 0
        assert moved.any()
        assert not np.any(moved & ~influenced), f"{name} moved vertices that do not depend on it"
        assert np.all(moved[influenced & (body.weights[:, below[j]].sum(axis=1) > 1e-3)])


def test_correspondence_subset_covers_every_body_part(body):
    c = body.correspondence_vertices
    assert len(np.unique(c)) == len(c)
    assert set(body.segment[c]) == set(range(N_JOINTS))
    assert 400 <= len(c) <= 500


def test_scaled_actor_changes_bone_lengths_and_keeps_the_weights(body):
    taller = body.scaled({"KneeLeft": 1.1, "KneeRight": 1.1, "AnkleLeft": 1.1, "AnkleRight": 1.1})
    thigh = lambda m: np.linalg.norm(m.rest_joints[JOINT_INDEX["KneeLeft"]] - m.rest_joints[JOINT_INDEX["HipLeft"]])  # noqa: E731
    assert thigh(taller) == pytest.approx(1.1 * thigh(body))
    np.testing.assert_allclose(taller.rest_joints[JOINT_INDEX["Head"]], body.rest_joints[JOINT_INDEX["Head"]])
    assert taller.rest_vertices[:, 1].min() < body.rest_vertices[:, 1].min() - 0.05
    np.testing.assert_array_equal(taller.weights, body.weights)
    uniform = body.scaled(0.9)
    np.testing.assert_allclose(
        uniform.rest_joints - uniform.rest_joints[0], 0.9 * (body.rest_joints - body.rest_joints[0]), atol=1e-12
    )
    with pytest.raises(ValueError, match="bone_scales"):
        body.scaled({"Knee": 1.1})
    with pytest.raises(ValueError, match="bone_scales"):
        body.scaled(-1.0)


def test_cache_is_rebuilt_when_an_input_changes(data_dir, tmp_path, monkeypatch):
    import shutil

    monkeypatch.setenv("DEPTHPOSE_CACHE", str(tmp_path / "cache"))
    data = tmp_path / "data"
    shutil.copytree(data_dir / "makehuman", data / "makehuman")
    first = load_body_model(data, "proxy741")
    assert len(list((tmp_path / "cache" / "body").glob("*.npz"))) == 1
    again = load_body_model(data, "proxy741")
    np.testing.assert_array_equal(first.rest_vertices, again.rest_vertices)
    proxy = data / "makehuman" / "proxy741.proxy"
    lines = proxy.read_text().splitlines(keepends=True)
    k = lines.index("verts 0\n") + 1
    lines[k] = "0 1 2 1.0 0.0 0.0 0.0 0.0 0.0\n"  # bind the first vertex elsewhere
    proxy.chmod(0o644)
    proxy.write_text("".join(lines))
    changed = load_body_model(data, "proxy741")
    assert len(list((tmp_path / "cache" / "body").glob("*.npz"))) == 2
    assert not np.allclose(changed.rest_vertices, first.rest_vertices)


def test_missing_and_malformed_assets_give_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="data fetch"):
        load_body_model(tmp_path, "male1591")
    with pytest.raises(ValueError, match="unknown mesh 'robot'; choose one of .*proxy741, base"):
        load_body_model(tmp_path, "robot")
    bad = tmp_path / "bad.obj"
    bad.write_text("v 1 2\n")
    with pytest.raises(makehuman.AssetError, match="bad.obj:1"):
        makehuman.read_obj(bad)
    (tmp_path / "makehuman").mkdir()
    with pytest.raises(makehuman.AssetError, match="base.obj: file not found"):
        build_body_model(tmp_path, "male1591")
