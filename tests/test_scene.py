"""Scenes: YAML and MoveIt .scene files parse to the same solids, every bad field is one
line naming the object and the field, and poses (xyzw quaternions) land where they say."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import PipelineError
from pipeline.kinematics.pose import quat_to_matrix
from pipeline.scene import Scene

WORKBENCH = """
frame: base
objects:
  - name: table
    box: {size: [0.8, 1.2, 0.04]}
    pose: {position: [0.6, 0.0, -0.02], quaternion_xyzw: [0, 0, 0, 1]}
  - name: post
    cylinder: {radius: 0.02, length: 0.4}
    pose: {position: [0.6, 0.5, 0.2], quaternion_xyzw: [0, 0, 0.7071068, 0.7071068]}
  - name: ball
    sphere: {radius: 0.05}
    pose: {position: [0.4, 0.3, 0.1]}
  - name: bin
    mesh: {path: bin.stl, scale: 0.5}
    pose: {position: [0.5, -0.4, 0.0]}
"""


def write_stl(path, size=0.1) -> None:
    """An ASCII STL cube of edge ``size`` m centred at the origin (12 triangles)."""
    h = size / 2
    v = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
    tris = [
        (0, 1, 3),
        (0, 3, 2),
        (4, 6, 7),
        (4, 7, 5),
        (0, 4, 5),
        (0, 5, 1),
        (2, 3, 7),
        (2, 7, 6),
        (0, 2, 6),
        (0, 6, 4),
        (1, 5, 7),
        (1, 7, 3),
    ]
    lines = ["solid cube"]
    for a, b, c in tris:
        lines += [
            "facet normal 0 0 0",
            "outer loop",
            *(f"vertex {' '.join(map(str, v[i]))}" for i in (a, b, c)),
            "endloop",
            "endfacet",
        ]
    path.write_text("\n".join([*lines, "endsolid cube", ""]))


@pytest.fixture
def workbench(tmp_path):
    write_stl(tmp_path / "bin.stl")
    (tmp_path / "bench.yaml").write_text(WORKBENCH)
    return tmp_path / "bench.yaml"


def test_yaml_scene_parses_every_shape(workbench):
    s = Scene.load(workbench)
    assert [o.name for o in s.objects] == ["table", "post", "ball", "bin"] and s.frame == "base"
    table, post, ball, bin_ = s.objects
    assert table.size == (0.8, 1.2, 0.04) and np.allclose(table.pose[:3, 3], [0.6, 0, -0.02])
    assert post.size == (0.02, 0.4) and np.allclose(
        post.pose[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-6
    )
    assert ball.size == (0.05,) and np.allclose(ball.pose[:3, :3], np.eye(3))
    assert bin_.path.endswith("bin.stl") and bin_.size == (0.5,)


def test_quaternions_are_xyzw():
    R = quat_to_matrix(np.array([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]))
    assert np.allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)  # 90 deg about z


def test_code_and_file_build_the_same_scene(workbench):
    from_file = Scene.load(workbench)
    in_code = Scene(
        [
            Scene.box("table", [0.8, 1.2, 0.04], [0.6, 0.0, -0.02]),
            Scene.cylinder("post", 0.02, 0.4, [0.6, 0.5, 0.2], [0, 0, 0.7071068, 0.7071068]),
            Scene.sphere("ball", 0.05, [0.4, 0.3, 0.1]),
            Scene.mesh("bin", workbench.parent / "bin.stl", 0.5, [0.5, -0.4, 0.0]),
        ]
    )
    assert in_code.digest() == from_file.digest()


def test_moveit_scene_file_reads_as_the_yaml_one(tmp_path):
    """MoveIt's planning-scene text (the newer format: an object pose after each id, shape
    poses relative to it, colours, subframes), with an inline mesh."""
    text = """bench
* table
0.6 0 0
0 0 0 1
1
box
0.8 1.2 0.04
0 0 -0.02
0 0 0 1
0.5 0.5 0.5 1
0
* post and ball
0 0 0
0 0 0 1
2
cylinder
0.02 0.4
0.6 0.5 0.2
0 0 0.7071068 0.7071068
1 0 0 1
sphere
0.05
0.4 0.3 0.1
0 0 0 1
0 1 0 1
0
* tri
0 0 1
0 0 0 1
1
mesh
3 1
0 0 0
0.1 0 0
0 0.1 0
0 1 2
0 0 0
0 0 0 1
0 0 1 1
0
.
"""
    (tmp_path / "bench.scene").write_text(text)
    s = Scene.load(tmp_path / "bench.scene")
    assert [o.name for o in s.objects] == ["table", "post and ball", "post and ball/1", "tri"]
    ref = Scene(
        [
            Scene.box("table", [0.8, 1.2, 0.04], [0.6, 0.0, -0.02]),
            Scene.cylinder(
                "post and ball", 0.02, 0.4, [0.6, 0.5, 0.2], [0, 0, 0.7071068, 0.7071068]
            ),
            Scene.sphere("post and ball/1", 0.05, [0.4, 0.3, 0.1]),
        ]
    )
    for a, b in zip(s.objects[:3], ref.objects, strict=True):
        assert a.shape == b.shape and a.size == b.size and np.allclose(a.pose, b.pose)
    tri = s.objects[3]
    assert tri.vertices.shape == (3, 3) and np.allclose(tri.pose[:3, 3], [0, 0, 1])
    old = "bench\n* box\n1\nbox\n1 1 1\n0 0 0\n0 0 0 1\n0 0 0 1\n.\n"  # the older format
    (tmp_path / "old.scene").write_text(old)
    assert Scene.load(tmp_path / "old.scene").objects[0].size == (1.0, 1.0, 1.0)


@pytest.mark.parametrize(
    "edit, words",
    [
        (
            ("box: {size: [0.8, 1.2, 0.04]}", "cone: {radius: 1}"),
            "'table': unknown shape or key cone",
        ),
        (("size: [0.8, 1.2, 0.04]", "size: [0.8, 0, 0.04]"), "'table': box.size: 0 must be > 0"),
        (("size: [0.8, 1.2, 0.04]", "size: [0.8, -1, 0.04]"), "'table': box.size: -1 must be > 0"),
        (("size: [0.8, 1.2, 0.04]", "size: [800, 1.2, 0.04]"), "'table': box.size: 800 m exceeds"),
        (("size: [0.8, 1.2, 0.04]", "size: [0.8, 1.2]"), "'table': box.size: expected 3 numbers"),
        (("radius: 0.05", "radius: abc"), "'ball': sphere.radius: 'abc' is not a number"),
        (
            ("quaternion_xyzw: [0, 0, 0, 1]}", "quaternion_xyzw: [0, 0, 0, 2]}"),
            "'table': pose.quaternion_xyzw",
        ),
        (("path: bin.stl", "path: nope.stl"), "'bin': mesh.path"),
        (("name: ball", "name: table"), "'table': duplicate name"),
        (("frame: base", "frame: robot"), "frame must be 'base' or 'world'"),
    ],
)
def test_each_bad_field_is_one_line_naming_object_and_field(workbench, edit, words):
    workbench.write_text(WORKBENCH.replace(*edit))
    with pytest.raises(PipelineError, match=None) as e:
        Scene.load(workbench)
    msg = str(e.value)
    assert words in msg and "\n" not in msg, msg


def test_empty_unreadable_and_missing_scenes_are_one_line(tmp_path):
    (tmp_path / "empty.yaml").write_text("frame: base\nobjects: []\n")
    (tmp_path / "junk.yaml").write_text("objects: [\n")
    (tmp_path / "mesh.yaml").write_text("objects:\n  - name: m\n    mesh: {path: bad.stl}\n")
    (tmp_path / "bad.stl").write_bytes(b"\x00" * 10)
    for name, words in [
        ("empty.yaml", "non-empty list"),
        ("junk.yaml", "not readable YAML"),
        ("none.yaml", "file not found"),
        ("mesh.yaml", "'m'"),
    ]:
        with pytest.raises(PipelineError) as e:
            Scene.load(tmp_path / name)
        assert words in str(e.value) and "\n" not in str(e.value), str(e.value)
    with pytest.raises(PipelineError, match="holds no objects"):
        Scene([])


def test_a_world_scene_seen_from_a_moved_base(workbench):
    """in_base(T): each object's pose becomes inv(T) @ pose."""
    world = Scene.from_dict(
        {
            "frame": "world",
            "objects": [
                {"name": "b", "box": {"size": [1, 1, 1]}, "pose": {"position": [1.0, 2.0, 0.5]}}
            ],
        }
    )
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.array([0, 0, np.sin(0.3), np.cos(0.3)]))
    T[:3, 3] = [0.2, -0.1, 0.0]
    base = world.in_base(T)
    assert base.frame == "base"
    assert np.allclose(T @ base.objects[0].pose, world.objects[0].pose)


def test_the_dags_scene_files_load_from_any_working_directory(tmp_path, monkeypatch):
    """conf/scene/... (the DAG's defaults) resolve against this checkout when the command
    runs elsewhere; a file that is nowhere is still one line."""
    monkeypatch.chdir(tmp_path)
    assert len(Scene.load("conf/scene/workbench.yaml")) == 6
    with pytest.raises(PipelineError, match="file not found"):
        Scene.load("conf/scene/nope.yaml")
