"""`python -m envs.world.extract_objects`: makes the packaged real objects once.

Reads household meshes from the wheels (or installed copies) of two MIT-licensed
packages, robosuite 1.5.2 and metaworld 3.1.1 (`pip download --no-deps robosuite==1.5.2
metaworld==3.1.1`; neither is imported), applies the scale and placement their own MJCF
files give each mesh (so every object has its real size), decomposes each into convex
parts with coacd (`pip install coacd`; cached by mesh digest), rests it on its most
stable face and writes `<name>.npz` and `objects.json` to envs/world/data/real/. An
object that fails a check (non-manifold, cannot stand, too wide to grasp) is listed
under "rejected" in the manifest with its reason; nothing half-written is left.

  python -m envs.world.extract_objects --robosuite robosuite-1.5.2-py3-none-any.whl \
      --metaworld metaworld-3.1.1-py3-none-any.whl
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import tempfile
import zipfile
from typing import Sequence

import numpy as np

from envs.world import decompose as dec
from envs.world import real_objects as real

ROBOSUITE = ("robosuite", "1.5.2", "MIT (Copyright (c) 2022 Stanford Vision and Learning Lab "
             "and UT Robot Perception and Learning Lab)")
METAWORLD = ("metaworld", "3.1.1", "MIT (Copyright (c) 2019 Meta-World Team)")
_RS = "robosuite/models/assets/objects/meshes/"
_MW = "metaworld/assets/objects/meshes/"


@dataclasses.dataclass(frozen=True)
class Piece:
    """One mesh file of an object, placed as the source's MJCF places it."""

    file: str  # path inside the source package
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)  # the MJCF mesh scale
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the MJCF geom euler (rad, xyz)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the MJCF geom position (m)


@dataclasses.dataclass(frozen=True)
class Source:
    """An object: its name, split, package and pieces."""

    name: str  # object name
    split: str  # "train" or "test"
    package: tuple[str, str, str]  # (package, version, licence)
    pieces: tuple[Piece, ...]  # mesh files, merged into one mesh


SOURCES = (
    Source("mug", "test", METAWORLD, (Piece(_MW + "coffeemachine/mug.stl", pos=(0, 0, 0.034)),
                                      Piece(_MW + "coffeemachine/handle.stl",
                                            euler=(1.571, 0, 0), pos=(0.039, 0, 0.047)))),
    Source("can", "test", ROBOSUITE, (Piece(_RS + "can.stl"),)),
    Source("lemon", "test", ROBOSUITE, (Piece(_RS + "lemon.stl", scale=(1.5, 1.0, 1.0)),)),
    Source("milk", "test", ROBOSUITE, (Piece(_RS + "milk.stl", scale=(0.9, 0.9, 0.9)),)),
    Source("cup", "train", METAWORLD, (Piece(_MW + "coffeemachine/cup.stl"),)),
    Source("bread", "test", ROBOSUITE, (Piece(_RS + "bread.stl"),)),
    Source("cereal", "train", ROBOSUITE, (Piece(_RS + "cereal.stl"),)),
    Source("bottle", "test", ROBOSUITE, (Piece(_RS + "bottle.stl"),)),
    Source("puck", "train", METAWORLD, (Piece(_MW + "puck/puck.stl"),)),
)


def _euler_xyz(euler) -> np.ndarray:
    """f64[3,3] rotation of MuJoCo's default intrinsic x-y-z Euler angles (rad)."""
    out = np.eye(3)
    for axis, a in enumerate(euler):
        c, s = np.cos(a), np.sin(a)
        r = np.eye(3)
        i, j = [k for k in range(3) if k != axis]
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
        out = out @ r
    return out


def _read_piece(root: str, piece: Piece) -> tuple[np.ndarray, np.ndarray]:
    """The piece's checked mesh, scaled and placed (metres)."""
    if zipfile.is_zipfile(root):
        with zipfile.ZipFile(root) as z, tempfile.TemporaryDirectory() as tmp:
            try:
                z.extract(piece.file, tmp)
            except KeyError as exc:
                raise ValueError(f"{piece.file!r} is not in {root!r}") from exc
            try:
                v, f = dec.read_mesh(os.path.join(tmp, piece.file))
            except ValueError as exc:  # name the file inside the wheel, not the copy
                raise ValueError(str(exc).replace(os.path.join(tmp, piece.file),
                                                  f"{os.path.basename(root)}:{piece.file}"))
    else:
        v, f = dec.read_mesh(os.path.join(root, piece.file))
    v = (v * np.asarray(piece.scale)) @ _euler_xyz(piece.euler).T + np.asarray(piece.pos)
    return v, f


def extract(source: Source, root: str, config: dec.DecomposeConfig, cache_dir):
    """The ObjectShape of `source` from the package at `root` (wheel or folder)."""
    meshes = [_read_piece(root, p) for p in source.pieces]
    offsets = np.cumsum([0] + [len(v) for v, _ in meshes])[:-1]
    vertices = np.concatenate([v for v, _ in meshes])
    faces = np.concatenate([f + o for (_, f), o in zip(meshes, offsets)])
    vertices, faces = dec.check_mesh(vertices, faces, source.name)
    parts = dec.decompose(vertices, faces, config, cache_dir, source.name)
    return real.make_real_shape(source.name, vertices, faces, parts)


@dataclasses.dataclass(frozen=True)
class ExtractArgs:
    """Extracts the packaged real objects from the source packages' wheels."""

    robosuite: str = ""  # robosuite 1.5.2 wheel or the folder holding its package
    metaworld: str = ""  # metaworld 3.1.1 wheel or the folder holding its package
    out: str = ""  # output folder (default: the package's data/real)
    cache: str = os.path.join("~", ".cache", "nerp-jax", "convex")  # decomposition cache
    decompose: dec.DecomposeConfig = dec.DecomposeConfig()  # CoACD settings and budget


def main(argv: Sequence[str] | None = None) -> int:
    from envs import cli

    prog = "python -m envs.world.extract_objects"
    args = cli.parse(ExtractArgs, argv, prog=prog)
    roots = {"robosuite": args.robosuite, "metaworld": args.metaworld}
    for package, root in roots.items():  # checked before anything is written
        if not root:
            cli.fail(prog, f"--{package} is needed (the {package} wheel or the folder "
                           f"holding its package)")
        if not os.path.exists(root):
            cli.fail(prog, f"--{package}: {root!r} does not exist")
    out = args.out or real.data_dir()
    os.makedirs(out, exist_ok=True)
    cache = os.path.expanduser(args.cache)
    entries, rejected = [], []
    for source in SOURCES:
        package, version, licence = source.package
        record = {"name": source.name, "split": source.split, "package": package,
                  "version": version, "licence": licence,
                  "files": [dataclasses.asdict(p) for p in source.pieces]}
        try:
            shape = extract(source, roots[package], args.decompose, cache)
        except ValueError as exc:  # non-manifold, cannot stand, too wide: recorded
            rejected.append({**record, "reason": str(exc).replace(roots[package], package)})
            print(f"rejected {source.name}: {exc}")
            continue
        file = f"{source.name}.npz"
        digest = real.save_object(os.path.join(out, file), shape)
        extent = np.ptp(shape.visual[0], axis=0)
        entries.append({**record, "file": file, "sha256": digest,
                        "extent_m": [round(float(e), 4) for e in extent],
                        "parts": len(shape.parts),
                        "part_vertices": [len(p) for p in shape.parts],
                        "visual_faces": len(shape.visual[1])})
        print(f"{source.name}: {len(shape.parts)} parts, extent {np.round(extent, 3)} m")
    manifest = {"format": real.MANIFEST_FORMAT, "decompose": dataclasses.asdict(args.decompose),
                "objects": entries, "rejected": rejected}
    tmp = os.path.join(out, real.MANIFEST + ".tmp")
    with open(tmp, "w") as f:
        json.dump(manifest, f, indent=1)
    os.replace(tmp, os.path.join(out, real.MANIFEST))
    return 0


if __name__ == "__main__":
    sys.exit(main())
