"""Scenes: YAML and MoveIt .scene files parse to the same solids, every bad field is one
line naming the object and the field, and poses (xyzw quaternions) land where they say.
Under hostile input (issue 52's probe) each bound holds before anything is built, every
refusal is one short line, objects are validated and frozen however they are built, and
digests hash content with framed fields."""

from __future__ import annotations

import time

import numpy as np
import pytest

from pipeline import scene as S
from pipeline import shapes
from pipeline.errors import PipelineError
from pipeline.kinematics.pose import quat_to_matrix
from pipeline.scene import Scene, SceneObject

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


# -- hostile input ---------------------------------------------------------------------


def _load(tmp_path, text: str, name: str = "s.yaml") -> Scene:
    (tmp_path / name).write_text(text)
    return Scene.load(tmp_path / name)


def _one_line(e: pytest.ExceptionInfo, limit: int = 300) -> str:
    msg = str(e.value)
    assert "\n" not in msg and len(msg) < limit, msg[:400]
    return msg


BOX = "  - name: {n}\n    box: {{size: [0.1, 0.1, 0.1]}}\n    pose: {{position: [0.5, 0, 0.3]}}\n"


def test_a_yaml_alias_bomb_is_refused_before_it_expands(tmp_path):
    bomb = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
        for p, c in zip("abcdefgh", "bcdefghi", strict=True)
    )
    t = time.perf_counter()
    with pytest.raises(PipelineError) as e:
        _load(tmp_path, bomb + "objects: *i\n")
    assert time.perf_counter() - t < 5  # 387M leaves never built (a bound, not a benchmark)
    assert "aliases" in _one_line(e)


def test_deep_nesting_mixed_keys_and_repeated_keys_are_one_line(tmp_path):
    with pytest.raises(PipelineError) as e:
        _load(tmp_path, "objects: " + "[" * 100_000 + "]" * 100_000 + "\n")
    assert "nested" in _one_line(e)
    with pytest.raises(PipelineError) as e:
        _load(tmp_path, "objects: []\n1: a\nb: 2\n")
    assert "unknown key" in _one_line(e)
    with pytest.raises(PipelineError) as e:
        _load(tmp_path, "objects:\n" + BOX.format(n="a") + "objects:\n" + BOX.format(n="b"))
    assert "'objects'" in _one_line(e) and "twice" in str(e.value)


def test_an_unknown_key_inside_a_shape_is_refused(tmp_path):
    text = "objects:\n  - name: a\n    box: {size: [0.1, 0.1, 0.1], position: [1, 0, 0]}\n"
    with pytest.raises(PipelineError) as e:
        _load(tmp_path, text)
    assert "position" in _one_line(e) and "'a'" in str(e.value)


def test_huge_numbers_are_one_line_and_values_are_never_quoted_whole(tmp_path):
    big = "9" * 400
    for text in (
        f"objects:\n  - name: a\n    box: {{size: [{big}, 0.1, 0.1]}}\n",
        f"objects:\n  - name: a\n    sphere: {{radius: 0.1}}\n    pose: {{position: [{big}, 0, 0]}}\n",
        "objects:\n  - name: a\n    box: {size: [" + ", ".join(["0.1"] * 5000) + "]}\n",
    ):
        with pytest.raises(PipelineError) as e:
            _load(tmp_path, text)
        _one_line(e)


def test_objects_are_counted_before_they_are_built(tmp_path, monkeypatch):
    monkeypatch.setattr(S, "MAX_OBJECTS", 50)
    built = []
    real = S._object
    monkeypatch.setattr(S, "_object", lambda *a, **k: built.append(1) or real(*a, **k))
    with pytest.raises(PipelineError) as e:
        _load(tmp_path, "objects:\n" + "".join(BOX.format(n=f"b{i}") for i in range(51)))
    assert "51 objects exceed the limit 50" in _one_line(e) and not built
    from pipeline import scene_moveit

    monkeypatch.setattr(scene_moveit, "MAX_OBJECTS", 50)
    obj = "* b{i}\n1\nbox\n0.1 0.1 0.1\n0 0 0\n0 0 0 1\n0 0 0 0\n"
    with pytest.raises(PipelineError) as e:
        _load(tmp_path, "s\n" + "".join(obj.format(i=i) for i in range(51)) + ".\n", "s.scene")
    assert "exceed the limit 50" in _one_line(e)


def test_moveit_counts_take_ascii_digits_and_a_huge_token_is_not_quoted(tmp_path):
    obj = "s\n* b\n{n}\nbox\n0.1 0.1 0.1\n0 0 0\n0 0 0 1\n0 0 0 0\n.\n"
    with pytest.raises(PipelineError) as e:
        _load(tmp_path, obj.format(n="²"), "s.scene")
    assert "shape count" in _one_line(e)
    with pytest.raises(PipelineError) as e:
        _load(tmp_path, obj.format(n="x" * 1_000_000), "s.scene")
    assert "shape count" in _one_line(e)


def _ply_header(n_vertices: int, n_faces: int) -> bytes:
    return (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {n_vertices}\n"
        "property float x\nproperty float y\nproperty float z\n"
        f"element face {n_faces}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()


def test_mesh_files_are_bounded_before_coal_reads_them(tmp_path, monkeypatch):
    lying = tmp_path / "lie.ply"
    lying.write_bytes(_ply_header(2_000_000_000, 1) + b"\0" * 64)
    with pytest.raises(PipelineError) as e:
        Scene.mesh("m", lying)
    assert "header claims" in _one_line(e)
    small = tmp_path / "small.ply"
    small.write_bytes(_ply_header(1000, 1) + b"\0" * 64)
    with pytest.raises(PipelineError) as e:
        Scene.mesh("m", small)
    assert "more than its" in _one_line(e)
    write_stl(tmp_path / "cube.stl")
    monkeypatch.setattr(shapes, "MAX_MESH_FILE_BYTES", 100)
    with pytest.raises(PipelineError) as e:
        Scene.mesh("m", tmp_path / "cube.stl")
    assert "exceeds the limit" in _one_line(e)
    monkeypatch.setattr(shapes, "MAX_MESH_FILE_BYTES", 1 << 20)
    monkeypatch.setattr(shapes, "MAX_MESH_TRIANGLES", 11)
    with pytest.raises(PipelineError) as e:
        Scene.mesh("m", tmp_path / "cube.stl")
    assert "12 triangles exceed the limit 11" in _one_line(e)


def test_a_nan_vertex_in_a_mesh_file_is_refused(tmp_path):
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 1\nf 1 2 3\nf 1 2 4\n")
    with pytest.raises(PipelineError) as e:
        Scene.mesh("m", tmp_path / "nan.obj")
    assert "NaN" in _one_line(e)


def test_one_mesh_file_named_by_many_objects_is_read_once(tmp_path, monkeypatch):
    import coal

    write_stl(tmp_path / "cube.stl", 0.05)
    reads = []
    real = coal.MeshLoader

    class Counting:
        def __init__(self, *a):
            self.inner = real(*a)

        def load(self, *a):
            reads.append(a[0])
            return self.inner.load(*a)

    monkeypatch.setattr(coal, "MeshLoader", Counting)
    objs = [
        Scene.mesh(f"m{i}", tmp_path / "cube.stl", 1.0, (0.4, 0.01 * i, 0.3)) for i in range(300)
    ]
    scene = Scene(tuple(objs))
    assert len(reads) <= 2  # one probe read (finite vertices) and one load, for 300 objects
    assert scene.objects[0].content == scene.objects[299].content


def test_a_changed_mesh_file_is_a_new_scene(tmp_path):
    write_stl(tmp_path / "m.stl", 0.1)
    a = Scene([Scene.mesh("m", tmp_path / "m.stl")])
    time.sleep(0.01)
    write_stl(tmp_path / "m.stl", 0.3)  # the same path, another mesh
    b = Scene([Scene.mesh("m", tmp_path / "m.stl")])
    assert a.digest() != b.digest()


def test_digests_frame_their_fields(tmp_path):
    """Two inline meshes whose vertex and triangle bytes concatenate alike: the extra vertex
    of the second is the first triangle's bytes read as floats (denormals, finite)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    t = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3]], np.int64)
    v2 = np.vstack([v, t[:1].view(np.float64)])
    a = SceneObject("m", "mesh", (1.0,), np.eye(4), vertices=v, triangles=t)
    b = SceneObject("m", "mesh", (1.0,), np.eye(4), vertices=v2, triangles=t[1:])
    assert v.tobytes() + t.tobytes() == v2.tobytes() + t[1:].tobytes()
    assert Scene([a]).digest() != Scene([b]).digest()
    c = SceneObject("m", "mesh", (1.0,), np.eye(4), vertices=v, triangles=t[:2])
    assert Scene([a]).digest() != Scene([c]).digest()  # one triangle fewer


@pytest.mark.parametrize(
    "kw, word",
    [
        ({"size": (float("nan"), 1, 1)}, "not finite"),
        ({"size": (-1, 1, 1)}, "> 0"),
        ({"size": (1, 1)}, "takes 3"),
        ({"pose": np.full((4, 4), np.nan)}, "NaN"),
        ({"pose": np.diag([2.0, 2, 2, 1])}, "rigid"),
        ({"pose": np.eye(3)}, "4x4"),
        ({"shape": "cone", "size": (1,)}, "not one of"),
        ({"padding": -0.1}, "padding"),
        ({"name": ""}, "name"),
    ],
)
def test_objects_built_directly_are_validated(kw, word):
    args = {"name": "b", "shape": "box", "size": (0.1, 0.1, 0.1), "pose": np.eye(4)} | kw
    with pytest.raises(PipelineError, match=word):
        SceneObject(**args)


def test_objects_are_frozen_and_in_base_takes_a_rigid_transform(tmp_path):
    pose = np.eye(4)
    o = SceneObject("b", "box", (0.1, 0.1, 0.1), pose)
    pose[0, 3] = 5.0  # the caller's array is not the object's
    assert o.pose[0, 3] == 0.0
    with pytest.raises(ValueError):
        o.pose[0, 3] = 1.0
    world = Scene([o], frame="world")
    for T in (np.full((4, 4), np.nan), np.diag([2.0, 2, 2, 1])):
        with pytest.raises(PipelineError, match="T_world_base"):
            world.in_base(T)


def test_move_add_remove_give_new_scenes():
    s = Scene([Scene.box("a", [0.1] * 3, [0.5, 0, 0.3]), Scene.sphere("b", 0.1, [0.3, 0.3, 0.3])])
    m = s.move("a", [0.6, 0.1, 0.3], [0, 0, 0.7071068, 0.7071068])
    assert np.allclose(m.objects[0].pose[:3, 3], [0.6, 0.1, 0.3]) and m.objects[1] is s.objects[1]
    assert np.allclose(s.objects[0].pose[:3, 3], [0.5, 0, 0.3]) and m.digest() != s.digest()
    assert [o.name for o in s.add(Scene.sphere("c", 0.1)).objects] == ["a", "b", "c"]
    assert [o.name for o in s.remove("a").objects] == ["b"]
    for call in (lambda: s.move("zz"), lambda: s.add(Scene.sphere("a", 0.1))):
        with pytest.raises(PipelineError):
            call()
