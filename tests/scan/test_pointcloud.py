"""Point cloud and mesh files: round trips and clear errors for bad files."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import FileFormatError
from pipeline.scan import pointcloud as pc


@pytest.fixture
def cloud():
    rng = np.random.default_rng(3)
    points = rng.normal(size=(200, 3))
    normals = rng.normal(size=(200, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return points, normals


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip_with_and_without_normals(tmp_path, cloud, binary):
    points, normals = cloud
    path = tmp_path / "scan.ply"
    pc.write_point_cloud(path, points, normals, binary=binary, comments=["made by a test"])
    back = pc.read_point_cloud(path)
    assert np.allclose(back.points, points, atol=1e-6)
    assert np.allclose(back.normals, normals, atol=1e-6)
    assert back.comments == ["made by a test"]
    pc.write_point_cloud(path, points, binary=binary)
    assert pc.read_point_cloud(path).normals is None


def test_ply_mesh_round_trip_and_big_endian_with_extra_properties(tmp_path):
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    path = tmp_path / "tet.ply"
    pc.write_mesh(path, vertices, faces)
    v, f = pc.read_mesh(path)
    assert np.allclose(v, vertices) and np.array_equal(f, faces)

    # Big-endian, colour and intensity properties, a quad and a triangle, an extra element.
    record = np.dtype([("x", ">f8"), ("red", "u1"), ("y", ">f8"), ("z", ">f8"), ("i", ">f4")])
    table = np.zeros(4, record)
    table["x"], table["y"], table["z"] = vertices.T
    header = (
        b"ply\nformat binary_big_endian 1.0\ncomment scanner export\n"
        b"element vertex 4\nproperty double x\nproperty uchar red\nproperty double y\n"
        b"property double z\nproperty float i\n"
        b"element face 2\nproperty list uchar int vertex_indices\n"
        b"element note 1\nproperty short code\nend_header\n"
    )
    body = table.tobytes()
    body += bytes([4]) + np.array([0, 1, 2, 3], ">i4").tobytes()
    body += bytes([3]) + np.array([1, 2, 3], ">i4").tobytes()
    body += np.array([7], ">i2").tobytes()
    path.write_bytes(header + body)
    v, f = pc.read_mesh(path)
    assert np.allclose(v, vertices)
    assert f.tolist() == [[0, 1, 2], [0, 2, 3], [1, 2, 3]]


def test_obj_quads_become_triangles_and_obj_vertices_are_a_cloud(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_text(
        "# two quads\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 2 1 0\n"
        "vn 0 0 1\nf 1//1 2//1 3//1 4//1\nf -5/1/1 5 6 3\n"
    )
    vertices, faces = pc.read_mesh(path)
    assert vertices.shape == (6, 3)
    assert faces.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]]
    out = tmp_path / "out.obj"
    pc.write_mesh(out, vertices, faces)
    v2, f2 = pc.read_mesh(out)
    assert np.allclose(v2, vertices) and np.array_equal(f2, faces)
    with pytest.raises(FileFormatError, match="only 6 points"):
        pc.read_point_cloud(path)


def test_xyz_with_normals_colours_and_commas(tmp_path, cloud):
    points, normals = cloud
    path = tmp_path / "scan.xyz"
    pc.write_point_cloud(path, points, normals)
    back = pc.read_point_cloud(path)
    assert np.allclose(back.points, points, atol=1e-5) and back.normals is not None
    rows = [f"{x},{y},{z},200,10,30" for x, y, z in points]
    path.write_text("# x,y,z,r,g,b\n" + "\n".join(rows) + "\n")
    back = pc.read_point_cloud(path)
    assert back.normals is None and np.allclose(back.points, points, atol=1e-5)


def _ascii_ply(n, rows):
    return (
        f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    ) + "".join(r + "\n" for r in rows)


@pytest.mark.parametrize(
    "name, content, match",
    [
        ("bad.ply", "plx\nformat ascii 1.0\nend_header\n", "not a PLY file"),
        ("bad.ply", "ply\nformat binary_middle_endian 1.0\nend_header\n", "unknown PLY format"),
        ("bad.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n", "end_header"),
        ("empty.ply", _ascii_ply(0, []), "only 0 points"),
        ("tiny.ply", _ascii_ply(3, ["0 0 0", "1 0 0", "0 1 0"]), "only 3 points"),
        ("nan.ply", _ascii_ply(12, ["0 0 0"] * 5 + ["nan 1 2"] + ["1 1 1"] * 6), "NaN or infinite"),
        ("short.ply", _ascii_ply(12, ["0 0 0"] * 11), "truncated"),
        ("cols.ply", _ascii_ply(12, ["0 0 0"] * 11 + ["1 2"]), r"cols\.ply:19: element .vertex. needs 3 values"),
        ("noxyz.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float q\nend_header\n1\n", "no x, y, z"),
        ("inf.xyz", "0 0 0\n" * 11 + "inf 0 0\n", r"inf\.xyz:12: .*NaN or infinite"),
        ("word.xyz", "0 0 0\n" * 4 + "1 2 three\n", r"word\.xyz:5: non-numeric"),
        ("face.obj", "v 0 0 0\nv 1 0 0\nf 1 2 3\n", r"face\.obj:3: face refers to vertex 3"),
        ("scan.las", "whatever", "unknown point cloud format"),
    ],
)
def test_bad_files_raise_file_format_error_naming_the_file(tmp_path, name, content, match):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(FileFormatError, match=match) as info:
        if name.endswith(".obj"):
            pc.read_mesh(path)
        else:
            pc.read_point_cloud(path)
    assert str(path) in str(info.value)


def test_truncated_binary_ply_is_reported(tmp_path, cloud):
    points, _ = cloud
    path = tmp_path / "cut.ply"
    pc.write_point_cloud(path, points)
    data = path.read_bytes()
    path.write_bytes(data[:-7])
    with pytest.raises(FileFormatError, match="truncated binary data: element 'vertex'"):
        pc.read_point_cloud(path)
    path.write_bytes(data + b"\0" * 12)
    with pytest.raises(FileFormatError, match="12 bytes after the last declared element"):
        pc.read_point_cloud(path)
