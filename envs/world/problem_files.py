"""Problem files: a `Problem` in one .npz file (arrays plus a JSON header), read back whole.

Every object keeps its hull, colour, convex collision parts and visual mesh (real
objects have both), so a saved problem loads as the same problem. Ragged per-object
arrays are stored flat with their lengths (`vertex_counts` and `vertices`, ...). Files
written before parts and visual meshes were stored load with neither.
"""

from __future__ import annotations

import json
import os
from typing import Sequence

import numpy as np

from envs.world.objects import ObjectShape
from envs.world.problems import Problem

FORMAT = "nerp_problem_v1"  # the header's "format" (files without parts read the same)


def _flat(arrays: Sequence[np.ndarray], width: int, dtype) -> tuple[np.ndarray, np.ndarray]:
    """(lengths int[K], rows [sum lengths, width]) of K ragged arrays of `width` columns."""
    lengths = np.array([len(a) for a in arrays], np.int64)
    rows = np.concatenate([np.asarray(a, dtype).reshape(-1, width) for a in arrays]) \
        if arrays else np.zeros((0, width), dtype)
    return lengths, rows


def _ragged(lengths: np.ndarray, rows: np.ndarray) -> list[np.ndarray]:
    """The arrays `_flat` stored: `rows` cut after each of `lengths`."""
    return np.split(rows, np.cumsum(lengths)[:-1]) if len(lengths) else []


def save_problem(path, problem: Problem) -> None:
    """Writes `problem` to one .npz file (arrays plus a JSON header)."""
    shapes = problem.shapes
    header = {"format": FORMAT, "seed": problem.seed, "split": problem.split,
              "table_height": problem.table_height,
              "names": [s.name for s in shapes],
              "families": [s.family for s in shapes],
              "rgba": [list(s.rgba) for s in shapes],
              "has_color": [s.has_color for s in shapes]}
    vertex_counts, vertices = _flat([s.vertices for s in shapes], 3, np.float64)
    face_counts, faces = _flat([s.faces for s in shapes], 3, np.int64)
    part_counts, part_vertices = _flat([p for s in shapes for p in s.parts], 3, np.float64)
    visuals = [s.visual or (np.zeros((0, 3)), np.zeros((0, 3), np.int64)) for s in shapes]
    visual_vertex_counts, visual_vertices = _flat([v for v, _ in visuals], 3, np.float64)
    visual_face_counts, visual_faces = _flat([f for _, f in visuals], 3, np.int64)
    with open(os.fspath(path), "wb") as f:
        np.savez(f, header=np.array(json.dumps(header)),
                 table_half_extents=problem.table_half_extents,
                 table_center=problem.table_center, start_pos=problem.start_pos,
                 goal_pos=problem.goal_pos, yaw=problem.yaw, groups=problem.groups,
                 vertex_counts=vertex_counts, face_counts=face_counts, vertices=vertices,
                 faces=faces, parts_per_object=np.array([len(s.parts) for s in shapes]),
                 part_counts=part_counts, part_vertices=part_vertices,
                 visual_vertex_counts=visual_vertex_counts, visual_vertices=visual_vertices,
                 visual_face_counts=visual_face_counts, visual_faces=visual_faces)


def _shapes(header: dict, data: dict) -> tuple[ObjectShape, ...]:
    """The objects of a problem file's header and arrays."""
    n = len(header["names"])
    vertices = _ragged(data["vertex_counts"], data["vertices"])
    faces = _ragged(data["face_counts"], data["faces"])
    if "parts_per_object" in data:
        flat_parts = _ragged(data["part_counts"], data["part_vertices"])
        parts = _ragged(data["parts_per_object"], np.arange(len(flat_parts)))
        parts = [tuple(flat_parts[k] for k in index) for index in parts]
        visual = [(v, f) if len(v) else None for v, f in zip(
            _ragged(data["visual_vertex_counts"], data["visual_vertices"]),
            _ragged(data["visual_face_counts"], data["visual_faces"]), strict=True)]
    else:  # written before parts and visual meshes were stored
        parts, visual = [()] * n, [None] * n
    has_color = header.get("has_color", [True] * n)
    return tuple(
        ObjectShape(name, family, v, f, tuple(rgba), has_color=c, parts=p, visual=w)
        for name, family, v, f, rgba, c, p, w in zip(
            header["names"], header["families"], vertices, faces, header["rgba"], has_color,
            parts, visual, strict=True))


def load_problem(path) -> Problem:
    """Reads a problem written by `save_problem`; ValueError naming the file if invalid."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"problem file {path!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        header = json.loads(str(data["header"]))
        if header.get("format") != FORMAT:
            raise ValueError(f"unknown format {header.get('format')!r}")
        return Problem(table_half_extents=data["table_half_extents"],
                       table_height=header["table_height"], shapes=_shapes(header, data),
                       start_pos=data["start_pos"], goal_pos=data["goal_pos"],
                       yaw=data["yaw"], seed=header["seed"], split=header["split"],
                       table_center=data["table_center"], groups=data.get("groups"))
    except Exception as exc:
        raise ValueError(f"problem file {path!r} is not a valid problem: {exc}") from exc
