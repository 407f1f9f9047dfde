"""Scenes under hostile input (issue 52's probe): each bound holds before anything is built,
every refusal is one short line, objects are validated and frozen however they are built,
and digests hash content with framed fields."""

from __future__ import annotations

import time

import numpy as np
import pytest

from pipeline import scene as S
from pipeline import shapes
from pipeline.errors import PipelineError
from pipeline.scene import Scene, SceneObject
from tests.test_scene import write_stl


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
