"""Point cloud and triangle mesh files: PLY (ASCII and binary), XYZ text and OBJ.

Scanners export point clouds in many dialects, so the readers accept the common ones
(PLY with any extra vertex properties and elements, XYZ with or without normals or
colours, OBJ vertices) and refuse anything they cannot read with a
:class:`FileFormatError` that names the file, the line or element, and the problem.
Coordinates must be finite: a NaN in a scan would silently poison every later fit.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core import FileFormatError, atomic_write

MIN_POINTS = 10
POINT_CLOUD_SUFFIXES = (".ply", ".xyz", ".xyzn", ".txt", ".pts", ".asc", ".obj")
MESH_SUFFIXES = (".obj", ".ply")

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class PointCloud:
    """Points (n, 3) in file units, optional unit normals (n, 3), and the file's comments."""

    points: np.ndarray
    normals: np.ndarray | None = None
    comments: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.points)


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list  # (name, dtype) or (name, count_dtype, item_dtype) for lists
    data: dict = field(default_factory=dict)  # property name -> array (lists: list of arrays or 2-D array)
    header_line: int = 0


# --------------------------------------------------------------------------- PLY reading


def read_ply(path) -> tuple[list[PlyElement], list[str]]:
    """Parse a PLY file into its elements (with property arrays) and its comments."""
    path = Path(path)
    raw = path.read_bytes()
    if not raw.startswith(b"ply"):
        raise FileFormatError(path, "not a PLY file (it must start with 'ply')", line=1)
    end = re.search(rb"end_header[ \t]*\r?\n", raw)
    if end is None:
        raise FileFormatError(path, "PLY header has no 'end_header' line")
    header = raw[: end.start()].decode("ascii", errors="replace").splitlines()
    fmt, elements, comments = _parse_ply_header(path, header)
    body = raw[end.end() :]
    if _PLY_FORMATS[fmt] is None:
        _read_ply_ascii(path, body, elements, first_line=len(header) + 2)
    else:
        _read_ply_binary(path, body, elements, _PLY_FORMATS[fmt])
    return elements, comments


def _parse_ply_header(path, header):
    fmt = None
    seen_format = False
    elements: list[PlyElement] = []
    comments: list[str] = []
    for lineno, line in enumerate(header, start=1):
        words = line.split()
        if lineno == 1:
            if words != ["ply"]:
                raise FileFormatError(path, "not a PLY file (first line must be 'ply')", line=1)
            continue
        if not words:
            continue
        key = words[0]
        if key == "format":
            if len(words) != 3 or words[1] not in _PLY_FORMATS:
                raise FileFormatError(
                    path,
                    f"unknown PLY format {' '.join(words[1:])!r} "
                    f"(expected ascii, binary_little_endian or binary_big_endian)",
                    line=lineno,
                )
            fmt = words[1]
            seen_format = True
        elif key in ("comment", "obj_info"):
            comments.append(line.partition(" ")[2].strip())
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise FileFormatError(
                    path, f"bad element line {line.strip()!r} (expected 'element NAME COUNT')", line=lineno
                )
            elements.append(PlyElement(words[1], int(words[2]), [], header_line=lineno))
        elif key == "property":
            if not elements:
                raise FileFormatError(path, "property before any element", line=lineno)
            if len(words) == 5 and words[1] == "list":
                if words[2] not in _PLY_TYPES or words[3] not in _PLY_TYPES:
                    raise FileFormatError(path, f"unknown PLY type in {line.strip()!r}", line=lineno)
                if _PLY_TYPES[words[2]][0] == "f":
                    raise FileFormatError(path, "a list count must be an integer type", line=lineno)
                elements[-1].properties.append((words[4], _PLY_TYPES[words[2]], _PLY_TYPES[words[3]]))
            elif len(words) == 3:
                if words[1] not in _PLY_TYPES:
                    raise FileFormatError(path, f"unknown PLY type {words[1]!r}", line=lineno)
                elements[-1].properties.append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise FileFormatError(path, f"bad property line {line.strip()!r}", line=lineno)
        else:
            raise FileFormatError(path, f"unknown PLY header keyword {key!r}", line=lineno)
    if not seen_format:
        raise FileFormatError(path, "PLY header has no 'format' line")
    return fmt, elements, comments


def _is_fixed(element: PlyElement) -> bool:
    return all(len(p) == 2 for p in element.properties)


def _read_ply_ascii(path, body: bytes, elements, first_line: int):
    lines = body.decode("ascii", errors="replace").splitlines()
    # Element records are one per line; blank lines are tolerated between them.
    numbered = [(first_line + i, text) for i, text in enumerate(lines) if text.strip()]
    cursor = 0
    for element in elements:
        records = numbered[cursor : cursor + element.count]
        if len(records) < element.count:
            raise FileFormatError(
                path,
                f"truncated: element '{element.name}' declares {element.count} "
                f"records but only {len(records)} remain in the file",
            )
        cursor += element.count
        if _is_fixed(element):
            width = len(element.properties)
            rows = [text.split() for _, text in records]
            for (lineno, _), row in zip(records, rows):
                if len(row) != width:
                    raise FileFormatError(
                        path, f"element '{element.name}' needs {width} values, found {len(row)}", line=lineno
                    )
            try:
                table = np.array(rows, dtype=float).reshape(element.count, width)
            except ValueError:
                for (lineno, _), row in zip(records, rows):
                    try:
                        [float(v) for v in row]
                    except ValueError:
                        raise FileFormatError(
                            path, f"element '{element.name}': non-numeric value in {' '.join(row)!r}", line=lineno
                        ) from None
                raise
            for column, (name, dtype) in enumerate(element.properties):
                element.data[name] = table[:, column].astype(dtype) if dtype[0] != "f" else table[:, column]
        else:
            columns = {p[0]: [] for p in element.properties}
            for lineno, text in records:
                words = text.split()
                pos = 0
                try:
                    for prop in element.properties:
                        if len(prop) == 2:
                            columns[prop[0]].append(float(words[pos]))
                            pos += 1
                        else:
                            n = int(words[pos])
                            if n < 0 or pos + 1 + n > len(words):
                                raise IndexError
                            columns[prop[0]].append(np.array(words[pos + 1 : pos + 1 + n], dtype=float))
                            pos += 1 + n
                except (IndexError, ValueError):
                    raise FileFormatError(
                        path, f"element '{element.name}': cannot read record {text.strip()!r}", line=lineno
                    ) from None
                if pos != len(words):
                    raise FileFormatError(
                        path, f"element '{element.name}': {len(words) - pos} extra values", line=lineno
                    )
            for prop in element.properties:
                values = columns[prop[0]]
                element.data[prop[0]] = (
                    np.asarray(values, dtype=float) if len(prop) == 2 else _stack_lists(values, prop[2])
                )
    extra = numbered[cursor:]
    if extra:
        raise FileFormatError(path, f"{len(extra)} lines after the last declared element", line=extra[0][0])


def _stack_lists(values, dtype):
    """Equal-length lists become one 2-D array, ragged ones stay a list of arrays."""
    if values and all(len(v) == len(values[0]) for v in values):
        return np.asarray(values).astype(dtype).reshape(len(values), len(values[0]))
    return [np.asarray(v).astype(dtype) for v in values]


def _read_ply_binary(path, body: bytes, elements, order: str):
    offset = 0
    for element in elements:
        if _is_fixed(element):
            dtype = np.dtype([(name, order + t) for name, t in element.properties])
            need = dtype.itemsize * element.count
            if offset + need > len(body):
                raise FileFormatError(
                    path,
                    f"truncated binary data: element '{element.name}' "
                    f"needs {need} bytes from byte {offset} of the body, "
                    f"only {len(body) - offset} remain",
                )
            table = np.frombuffer(body, dtype=dtype, count=element.count, offset=offset)
            for name, _ in element.properties:
                element.data[name] = table[name].astype(table[name].dtype.newbyteorder("="))
            offset += need
        else:
            offset = _read_binary_lists(path, body, offset, element, order)
    if offset != len(body):
        raise FileFormatError(
            path, f"{len(body) - offset} bytes after the last declared element (wrong element counts or format?)"
        )


def _read_binary_lists(path, body, offset, element, order):
    # Fast path: every list has the same length as the first one (all-triangle or all-quad faces).
    if len(element.properties) == 1 and element.count > 0:
        name, ctype, itype = element.properties[0]
        csize = np.dtype(ctype).itemsize
        if offset + csize > len(body):
            raise FileFormatError(path, f"truncated binary data in element '{element.name}'")
        n = int(np.frombuffer(body, dtype=order + ctype, count=1, offset=offset)[0])
        if n >= 0:
            dtype = np.dtype([("n", order + ctype), ("v", order + itype, (n,))])
            need = dtype.itemsize * element.count
            if offset + need <= len(body):
                table = np.frombuffer(body, dtype=dtype, count=element.count, offset=offset)
                if np.all(table["n"] == n):
                    element.data[name] = table["v"].astype(np.dtype(itype)).reshape(element.count, n)
                    return offset + need
    columns = {p[0]: [] for p in element.properties}
    for index in range(element.count):
        for prop in element.properties:
            if len(prop) == 2:
                size = np.dtype(prop[1]).itemsize
                if offset + size > len(body):
                    raise _truncated(path, element, index)
                columns[prop[0]].append(np.frombuffer(body, order + prop[1], 1, offset)[0])
                offset += size
            else:
                csize = np.dtype(prop[1]).itemsize
                if offset + csize > len(body):
                    raise _truncated(path, element, index)
                n = int(np.frombuffer(body, order + prop[1], 1, offset)[0])
                offset += csize
                size = np.dtype(prop[2]).itemsize * n
                if n < 0 or offset + size > len(body):
                    raise _truncated(path, element, index)
                columns[prop[0]].append(np.frombuffer(body, order + prop[2], n, offset))
                offset += size
    for prop in element.properties:
        values = columns[prop[0]]
        element.data[prop[0]] = (
            np.asarray(values, dtype=np.dtype(prop[1])) if len(prop) == 2 else _stack_lists(values, prop[2])
        )
    return offset


def _truncated(path, element, index):
    return FileFormatError(
        path, f"truncated binary data in element '{element.name}' at record {index} of {element.count}"
    )


def _ply_element(path, elements, name, required=True):
    for element in elements:
        if element.name == name:
            return element
    if required:
        raise FileFormatError(path, f"PLY file has no '{name}' element")
    return None


def _ply_vertices(path, elements):
    vertex = _ply_element(path, elements, "vertex")
    missing = [c for c in "xyz" if c not in vertex.data]
    if missing:
        raise FileFormatError(
            path, f"element 'vertex' has no {', '.join(missing)} property (line {vertex.header_line})"
        )
    points = np.column_stack([vertex.data[c] for c in "xyz"]).astype(float)
    normals = None
    if all(c in vertex.data for c in ("nx", "ny", "nz")):
        normals = np.column_stack([vertex.data[c] for c in ("nx", "ny", "nz")]).astype(float)
    return points, normals


# --------------------------------------------------------------------------- text formats


def _numeric_rows(path, lines_with_numbers, what):
    """Convert [(lineno, [tokens])] to a float array, naming the first bad line."""
    try:
        return np.array([row for _, row in lines_with_numbers], dtype=float)
    except ValueError:
        for lineno, row in lines_with_numbers:
            try:
                [float(v) for v in row]
            except ValueError:
                raise FileFormatError(path, f"non-numeric {what} {' '.join(row)!r}", line=lineno) from None
        raise


def read_xyz(path) -> PointCloud:
    """Whitespace- or comma-separated ``x y z [nx ny nz] [...]`` lines; ``#`` starts a comment.

    Six or more columns are taken as normals only when columns 4–6 are unit vectors
    (otherwise they are usually colours and are ignored).
    """
    path = Path(path)
    rows = []
    comments = []
    width = None
    with open(path, encoding="utf-8", errors="replace") as handle:
        for lineno, text in enumerate(handle, start=1):
            text, _, comment = text.partition("#")
            if comment.strip():
                comments.append(comment.strip())
            words = text.replace(",", " ").replace(";", " ").split()
            if not words:
                continue
            if len(words) < 3:
                raise FileFormatError(path, f"expected at least 3 coordinates, found {len(words)}", line=lineno)
            if width is None:
                width = len(words)
            elif len(words) != width:
                raise FileFormatError(
                    path, f"expected {width} columns like the first point, found {len(words)}", line=lineno
                )
            rows.append((lineno, words))
    if not rows:
        raise FileFormatError(path, "no points in the file")
    table = _numeric_rows(path, rows, "coordinates")
    points = table[:, :3]
    normals = None
    if width >= 6:
        candidate = table[:, 3:6]
        lengths = np.linalg.norm(candidate, axis=1)
        if np.all(np.isfinite(lengths)) and np.all(np.abs(lengths - 1.0) < 1e-2):
            normals = candidate
    _check_finite(path, points, [r[0] for r in rows])
    return PointCloud(points, normals, comments)


def read_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) and triangles (m, 3) of an OBJ file; polygons are fan-triangulated."""
    path = Path(path)
    vertices = []
    vertex_lines = []
    faces = []
    with open(path, encoding="utf-8", errors="replace") as handle:
        for lineno, text in enumerate(handle, start=1):
            if text.startswith("v "):
                words = text.split()
                if len(words) < 4:
                    raise FileFormatError(path, "vertex needs 3 coordinates", line=lineno)
                vertices.append((lineno, words[1:4]))
                vertex_lines.append(lineno)
            elif text.startswith("f "):
                words = text.split()[1:]
                if len(words) < 3:
                    raise FileFormatError(path, f"face needs at least 3 vertices, found {len(words)}", line=lineno)
                try:
                    indices = [int(w.split("/", 1)[0]) for w in words]
                except ValueError:
                    raise FileFormatError(path, f"bad face {text.strip()!r}", line=lineno) from None
                count = len(vertices)
                resolved = []
                for raw_index in indices:
                    index = raw_index - 1 if raw_index > 0 else count + raw_index
                    if raw_index == 0 or index < 0 or index >= count:
                        raise FileFormatError(
                            path, f"face refers to vertex {index + 1}, but only {count} are defined so far", line=lineno
                        )
                    resolved.append(index)
                for k in range(1, len(resolved) - 1):
                    faces.append((resolved[0], resolved[k], resolved[k + 1]))
    if not vertices:
        raise FileFormatError(path, "OBJ file has no vertices ('v x y z' lines)")
    points = _numeric_rows(path, vertices, "vertex")
    _check_finite(path, points, vertex_lines)
    return points, np.asarray(faces, dtype=np.int64).reshape(-1, 3)


def _check_finite(path, points, lines=None, what="vertex"):
    bad = ~np.all(np.isfinite(points), axis=1)
    if np.any(bad):
        first = int(np.argmax(bad))
        where = {"line": lines[first]} if lines is not None else {}
        message = f"{int(bad.sum())} points have NaN or infinite coordinates (first: {what} {first})"
        raise FileFormatError(path, message, **where)


# --------------------------------------------------------------------------- public readers


def read_point_cloud(path, min_points: int = MIN_POINTS) -> PointCloud:
    """Read a point cloud from PLY, XYZ-like text or OBJ (its vertices), validated."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(21, "is a directory", str(path))
    suffix = path.suffix.lower()
    if suffix == ".ply":
        elements, comments = read_ply(path)
        points, normals = _ply_vertices(path, elements)
        _check_finite(path, points)
        cloud = PointCloud(points, normals, comments)
    elif suffix == ".obj":
        points, _ = read_obj(path)
        cloud = PointCloud(points)
    elif suffix in POINT_CLOUD_SUFFIXES:
        cloud = read_xyz(path)
    else:
        raise FileFormatError(
            path, f"unknown point cloud format {suffix!r} (expected one of {', '.join(POINT_CLOUD_SUFFIXES)})"
        )
    if len(cloud) < min_points:
        raise FileFormatError(path, f"only {len(cloud)} points; at least {min_points} are needed")
    if cloud.normals is not None:
        lengths = np.linalg.norm(cloud.normals, axis=1)
        if not np.all(np.isfinite(lengths)) or np.any(lengths == 0):
            cloud.normals = None  # unusable normals are re-estimated, not trusted
        else:
            cloud.normals = cloud.normals / lengths[:, None]
    return cloud


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) and triangles (m, 3) from OBJ or PLY; polygons are fan-triangulated."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        vertices, faces = read_obj(path)
    elif suffix == ".ply":
        elements, _ = read_ply(path)
        vertices, _ = _ply_vertices(path, elements)
        _check_finite(path, vertices)
        face = _ply_element(path, elements, "face", required=False)
        faces = np.zeros((0, 3), dtype=np.int64)
        if face is not None:
            key = (
                "vertex_indices"
                if "vertex_indices" in face.data
                else ("vertex_index" if "vertex_index" in face.data else None)
            )
            if key is None:
                raise FileFormatError(path, "element 'face' has no vertex_indices property")
            faces = triangulate(face.data[key])
            if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
                raise FileFormatError(path, f"a face refers to a vertex outside 0..{len(vertices) - 1}")
    else:
        raise FileFormatError(path, f"unknown mesh format {suffix!r} (expected .obj or .ply)")
    if len(faces) == 0:
        raise FileFormatError(path, "mesh has no faces")
    return vertices, faces


def triangulate(polygons) -> np.ndarray:
    """Fan-triangulate a 2-D array or a list of index arrays into (m, 3) triangles."""
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        k = polygons.shape[1]
        if k < 3:
            return np.zeros((0, 3), dtype=np.int64)
        fans = [polygons[:, [0, j, j + 1]] for j in range(1, k - 1)]
        return np.stack(fans, axis=1).reshape(-1, 3).astype(np.int64)
    tris = []
    for poly in polygons:
        poly = np.asarray(poly, dtype=np.int64)
        for j in range(1, len(poly) - 1):
            tris.append((poly[0], poly[j], poly[j + 1]))
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


# --------------------------------------------------------------------------- writers


def _ply_header(fmt, n_vertices, vertex_props, n_faces, comments):
    lines = ["ply", f"format {fmt} 1.0"]
    lines += [f"comment {c}" for c in comments]
    lines.append(f"element vertex {n_vertices}")
    lines += [f"property {t} {name}" for name, t in vertex_props]
    if n_faces is not None:
        lines.append(f"element face {n_faces}")
        lines.append("property list uchar int vertex_indices")
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def write_ply(path, vertices, faces=None, normals=None, binary: bool = True, comments=()) -> None:
    """Write vertices (+ normals, + triangles) as PLY, binary little-endian by default."""
    vertices = np.asarray(vertices, dtype=float)
    columns = [vertices]
    props = [("x", "float"), ("y", "float"), ("z", "float")]
    if normals is not None:
        columns.append(np.asarray(normals, dtype=float))
        props += [("nx", "float"), ("ny", "float"), ("nz", "float")]
    table = np.hstack(columns)
    faces = None if faces is None else np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    header = _ply_header(
        "binary_little_endian" if binary else "ascii",
        len(vertices),
        props,
        None if faces is None else len(faces),
        comments,
    )
    with atomic_write(path, "wb") as handle:
        handle.write(header)
        if binary:
            handle.write(table.astype("<f4").tobytes())
            if faces is not None:
                record = np.dtype([("n", "u1"), ("v", "<i4", (3,))])
                packed = np.empty(len(faces), dtype=record)
                packed["n"] = 3
                packed["v"] = faces
                handle.write(packed.tobytes())
        else:
            text = io.StringIO()
            np.savetxt(text, table, fmt="%.7g")
            if faces is not None:
                np.savetxt(text, np.column_stack([np.full(len(faces), 3), faces]), fmt="%d")
            handle.write(text.getvalue().encode("ascii"))


def write_obj(path, vertices, faces, comments=()) -> None:
    """Write a triangle (or polygon) mesh as OBJ with 1-based indices."""
    text = io.StringIO()
    for comment in comments:
        text.write(f"# {comment}\n")
    np.savetxt(text, np.asarray(vertices, dtype=float), fmt="v %.6f %.6f %.6f")
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces):
        np.savetxt(text, faces + 1, fmt="f" + " %d" * faces.shape[1])
    with atomic_write(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(text.getvalue())


def write_xyz(path, points, normals=None) -> None:
    table = np.asarray(points, dtype=float)
    if normals is not None:
        table = np.hstack([table, np.asarray(normals, dtype=float)])
    text = io.StringIO()
    np.savetxt(text, table, fmt="%.7g")
    with atomic_write(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(text.getvalue())


def write_point_cloud(path, points, normals=None, binary: bool = True, comments=()) -> None:
    """Write a point cloud as PLY (default binary) or XYZ text, chosen by the suffix."""
    suffix = Path(path).suffix.lower()
    if suffix == ".ply":
        write_ply(path, points, normals=normals, binary=binary, comments=comments)
    elif suffix in (".xyz", ".xyzn", ".txt", ".pts", ".asc"):
        write_xyz(path, points, normals)
    else:
        raise FileFormatError(path, f"cannot write point clouds as {suffix!r} (use .ply or .xyz)")


def write_mesh(path, vertices, faces, comments=()) -> None:
    """Write a triangle mesh as OBJ or binary PLY, chosen by the suffix."""
    suffix = Path(path).suffix.lower()
    if suffix == ".obj":
        write_obj(path, vertices, faces, comments)
    elif suffix == ".ply":
        write_ply(path, vertices, faces=faces, comments=comments)
    else:
        raise FileFormatError(path, f"cannot write meshes as {suffix!r} (use .obj or .ply)")


__all__ = [
    "PointCloud",
    "read_point_cloud",
    "read_mesh",
    "read_ply",
    "read_obj",
    "read_xyz",
    "write_point_cloud",
    "write_mesh",
    "write_ply",
    "write_obj",
    "write_xyz",
    "triangulate",
    "MIN_POINTS",
]
