"""Point clouds in: PLY (binary, ASCII), PCD (ascii, binary, binary_compressed), .npy and a
ROS 2 PointCloud2 in an MCAP file read back to the points written; a depth image
back-projected by its pinhole; sensors' faults cleaned and counted; each bad file one line
naming the file and what is wrong; a cloud through YAML is the cloud built in code."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import clouds
from pipeline.errors import PipelineError
from pipeline.scene import Scene

POINTCLOUD2 = """std_msgs/Header header
uint32 height
uint32 width
PointField[] fields
bool is_bigendian
uint32 point_step
uint32 row_step
uint8[] data
bool is_dense
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: sensor_msgs/PointField
uint8 INT8    = 1
uint8 UINT8   = 2
uint8 INT16   = 3
uint8 UINT16  = 4
uint8 INT32   = 5
uint8 UINT32  = 6
uint8 FLOAT32 = 7
uint8 FLOAT64 = 8
string name
uint32 offset
uint8  datatype
uint32 count
"""


def _points(rng, n=500) -> np.ndarray:
    return rng.uniform(-0.5, 0.5, (n, 3)).astype(np.float32).astype(np.float64)


def write_ply(path, pts, binary=True, fields="xyz") -> None:
    from plyfile import PlyData, PlyElement

    v = np.zeros(len(pts), dtype=[(c, "f4") for c in fields])
    for i, c in enumerate(fields):
        v[c] = pts[:, i]
    PlyData([PlyElement.describe(v, "vertex")], text=not binary).write(str(path))


def write_mcap(path, clouds_by_topic: dict, extra_topic: str | None = None) -> None:
    """Each topic's clouds as PointCloud2 messages (x, y, z float32, and an intensity field
    between them and the next point, so offsets matter)."""
    from mcap_ros2.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/PointCloud2", POINTCLOUD2)
        for topic, cs in clouds_by_topic.items():
            for k, pts in enumerate(cs):
                rec = np.zeros(
                    len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("i", "<f4")]
                )
                rec["x"], rec["y"], rec["z"], rec["i"] = pts[:, 0], pts[:, 1], pts[:, 2], 7.0
                fields = [
                    {"name": c, "offset": 4 * j, "datatype": 7, "count": 1}
                    for j, c in enumerate(["x", "y", "z", "intensity"])
                ]
                msg = {
                    "header": {"stamp": {"sec": k, "nanosec": 0}, "frame_id": "camera"},
                    "height": 1,
                    "width": len(pts),
                    "fields": fields,
                    "is_bigendian": False,
                    "point_step": 16,
                    "row_step": 16 * len(pts),
                    "data": rec.tobytes(),
                    "is_dense": True,
                }
                w.write_message(topic, schema, msg, log_time=k, publish_time=k)
        if extra_topic:
            other = w.register_msgdef("std_msgs/msg/String", "string data\n")
            w.write_message(extra_topic, other, {"data": "hi"}, log_time=0, publish_time=0)
        w.finish()


@pytest.mark.parametrize("binary", [True, False])
def test_ply_reads_back(tmp_path, rng, binary):
    pts = _points(rng)
    write_ply(tmp_path / "c.ply", pts, binary)
    assert np.allclose(clouds.read(tmp_path / "c.ply", "cloud"), pts, atol=1e-6)


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_pcd_reads_back(tmp_path, rng, encoding):
    from pypcd4 import Encoding, PointCloud

    pts = _points(rng)
    PointCloud.from_xyz_points(pts.astype(np.float32)).save(
        str(tmp_path / "c.pcd"), encoding=getattr(Encoding, encoding.upper())
    )
    assert np.allclose(clouds.read(tmp_path / "c.pcd", "cloud"), pts, atol=1e-5)


def test_npy_and_mcap_read_back(tmp_path, rng):
    pts = _points(rng)
    np.save(tmp_path / "c.npy", pts)
    assert np.array_equal(clouds.read(tmp_path / "c.npy", "cloud"), pts)
    a, b = pts, _points(rng, 300)
    write_mcap(tmp_path / "bag.mcap", {"/camera/points": [a, b]})
    last = clouds.read_mcap(tmp_path / "bag.mcap", "/camera/points", None, "cloud")
    first = clouds.read_mcap(tmp_path / "bag.mcap", "/camera/points", 0, "cloud")
    assert np.allclose(last, b, atol=1e-6) and np.allclose(first, a, atol=1e-6)


def test_a_depth_image_back_projects_through_its_pinhole():
    K = np.array([[500.0, 0, 32], [0, 400.0, 24], [0, 0, 1]])
    depth = np.full((48, 64), 1.25, np.float32)
    depth[0, 0], depth[1, 1], depth[2, 2] = 0, np.nan, 9.0  # no return, no return, too far
    pts = clouds.from_depth(depth, K, max_range=5.0)
    assert len(pts) == 48 * 64 - 3 and np.allclose(pts[:, 2], 1.25)
    u, v = 40, 30  # pixel (u, v) -> x = (u - cx) z / fx, y = (v - cy) z / fy
    assert np.isclose(pts[:, 0], (u - 32) * 1.25 / 500).any()
    assert np.isclose(pts[:, 1], (v - 24) * 1.25 / 400).any()
    mm = clouds.from_depth((np.nan_to_num(depth) * 1000).astype(np.uint16), K, max_range=5.0)
    assert np.allclose(np.sort(mm[:, 2]), np.sort(pts[:, 2]), atol=1e-3)
    T = np.eye(4)
    T[:3, 3] = [0.5, 0, 1.0]
    obj = Scene.depth("cam", depth, K, T, resolution=0.02, max_range=5.0)
    assert obj.shape == "points" and np.allclose(obj.pose, T) and len(obj.points) == len(pts)


def test_sensor_faults_are_cleaned_and_counted(rng):
    pts = np.vstack([np.repeat(_points(rng, 50), 3, axis=0), [[np.nan, 0, 0], [0, np.inf, 0]]])
    stray = np.array([[3.0, 3.0, 3.0]])  # a flying pixel, alone in its voxel
    obj = Scene.points("c", np.vstack([pts, stray]), 0.01, min_points=2)
    assert len(obj.points) == 150 and "2 NaN/inf points dropped" in obj.notes
    assert "1 points with < 2 within a cell dropped" in obj.notes
    assert Scene([obj]).notes == [f"c: {obj.notes}"]


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda d: write_ply(d / "c.ply", np.zeros((3, 2)), fields="xy"), ("c.ply", "without z")),
        (
            lambda d: (d / "c.ply").write_bytes(
                b"ply\nformat binary_little_endian 1.0\nelement vertex 99\nproperty float x\nend_header\n\0\0"
            ),
            ("c.ply", "unreadable"),
        ),
        (
            lambda d: (d / "c.pcd").write_text(
                "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n0 0 0\n1 1 1\n"
            ),
            ("c.pcd",),
        ),
        (
            lambda d: (d / "c.pcd").write_text(
                "VERSION 0.7\nFIELDS a b\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n0 0\n"
            ),
            ("c.pcd", "x, y, z"),
        ),
        (
            lambda d: (d / "c.pcd").write_text(
                "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 5\nHEIGHT 1\nPOINTS 5\nDATA ascii\n0 0 0\n1 1 1\n"
            ),
            ("c.pcd", "claims 5 points"),
        ),
        (lambda d: np.save(d / "c.npy", np.zeros((4, 2))), ("c.npy", "(N, 3)")),
        (lambda d: (d / "c.xyz").write_text("0 0 0\n"), ("c.xyz", ".ply")),
    ],
)
def test_each_bad_cloud_file_is_one_line_naming_it(tmp_path, make, words):
    make(tmp_path)
    f = next(p for p in tmp_path.iterdir())
    with pytest.raises(PipelineError) as e:
        clouds.read(f, "cloud")
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_bad_recordings_and_clouds_are_one_line(tmp_path, rng, monkeypatch):
    write_mcap(tmp_path / "bag.mcap", {"/camera/points": [_points(rng)]}, extra_topic="/chatter")
    cases = [
        (lambda: clouds.read_mcap(tmp_path / "bag.mcap", "/nope", None, "c"), "no topic '/nope'"),
        (
            lambda: clouds.read_mcap(tmp_path / "bag.mcap", "/chatter", None, "c"),
            "std_msgs/msg/String",
        ),
        (lambda: clouds.read_mcap(tmp_path / "bag.mcap", "/camera/points", 5, "c"), "no index 5"),
        (lambda: Scene.points("c", np.full((3, 3), np.nan)), "empty"),
        (lambda: Scene.points("c", _points(rng), resolution=0), "resolution"),
        (lambda: Scene.points("c", _points(rng), resolution=-1), "resolution"),
    ]
    for call, words in cases:
        with pytest.raises(PipelineError, match=words) as e:
            call()
        assert "\n" not in str(e.value)
    monkeypatch.setattr(clouds, "MAX_POINTS", 100)
    with pytest.raises(PipelineError, match="exceed the limit 100"):
        clouds.clean(_points(rng, 101), 0.01, 1, "c")


def test_a_cloud_through_yaml_is_the_cloud_built_in_code(tmp_path, rng, panda):
    """The same points as a PLY named in YAML, as an MCAP topic, and through
    Scene.points(): one digest, so one checker and the same answers."""
    from pipeline.kinematics.contact import SceneChecker

    pts = _points(rng, 2000) * 0.4 + [0.5, 0.0, 0.4]
    write_ply(tmp_path / "c.ply", pts)
    write_mcap(tmp_path / "bag.mcap", {"/camera/points": [pts]})
    pose = "pose: {position: [0.1, 0, 0], quaternion_xyzw: [0, 0, 0, 1]}"
    (tmp_path / "a.yaml").write_text(
        f"objects:\n  - name: c\n    points: {{path: c.ply, resolution: 0.02, min_points: 2}}\n    {pose}\n"
    )
    (tmp_path / "b.yaml").write_text(
        "objects:\n  - name: c\n    points: {mcap: bag.mcap, topic: /camera/points, "
        f"resolution: 0.02, min_points: 2}}\n    {pose}\n"
    )
    T = np.eye(4)
    T[0, 3] = 0.1
    code = Scene([Scene.points("c", pts.astype(np.float32), 0.02, T, min_points=2)])
    a, b = Scene.load(tmp_path / "a.yaml"), Scene.load(tmp_path / "b.yaml")
    assert a.digest() == b.digest() == code.digest()
    q = panda.sample_q(rng, 200)
    hit = SceneChecker(panda, code).in_collision(q)
    assert 0 < hit.sum() < 200 and np.array_equal(SceneChecker(panda, a).in_collision(q), hit)
