"""Scene description -> Mitsuba 3 XML + binary PLY meshes, the input format of Sionna RT.

Every box becomes a closed triangle mesh with outward faces; the ground is a single quad at
z = 0. Materials map to Sionna's ``itu-radio-material`` BSDF with a slab thickness.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from rfwm.infra.io import atomic_path
from rfwm.sim_bridge.scene.description import Box, SceneDescription

MATERIAL_THICKNESS_M = {
    "concrete": 0.2,
    "brick": 0.25,
    "wood": 0.05,
    "metal": 0.01,
    "glass": 0.01,
    "plasterboard": 0.02,
    "marble": 0.1,
    "medium_dry_ground": 1.0,
    "very_dry_ground": 1.0,
    "wet_ground": 1.0,
}

# 12 triangles of a unit cube [-0.5, 0.5]^3 with outward (counter-clockwise) winding.
_CUBE_VERTICES = np.array([[x, y, z] for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)])
_CUBE_FACES = np.array(
    [
        [0, 2, 1],
        [1, 2, 3],  # bottom (z-)
        [4, 5, 6],
        [5, 7, 6],  # top (z+)
        [0, 1, 4],
        [1, 5, 4],  # y-
        [2, 6, 3],
        [3, 6, 7],  # y+
        [0, 4, 2],
        [2, 4, 6],  # x-
        [1, 3, 5],
        [3, 7, 5],  # x+
    ],
    dtype=np.int32,
)


def box_mesh(box: Box) -> tuple[np.ndarray, np.ndarray]:
    """World-frame vertices ``(8, 3)`` float32 and faces ``(12, 3)`` int32 of a box."""
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    v = (_CUBE_VERTICES * np.asarray(box.size)) @ rot.T + np.asarray(box.center)
    return v.astype(np.float32), _CUBE_FACES.copy()


def ground_mesh(size: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    hx, hy = size[0] / 2, size[1] / 2
    v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], dtype=np.float32)
    return v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)


def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY with float vertices and uint8-counted int32 faces."""
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vertices)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    body = np.asarray(vertices, dtype="<f4").tobytes()
    body += b"".join(struct.pack("<B3i", 3, *map(int, f)) for f in faces)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(header + body)


def scene_xml(scene: SceneDescription, mesh_dir: str = "meshes") -> str:
    """The Mitsuba XML text for ``scene``; meshes are referenced as ``mesh_dir/<name>.ply``."""
    used = sorted({b.material for b in scene.boxes} | {scene.ground_material})
    lines = ['<scene version="2.1.0">']
    for m in used:
        lines += [
            f'  <bsdf type="itu-radio-material" id={quoteattr("mat-" + m)}>',
            f'    <string name="type" value={quoteattr(m)}/>',
            f'    <float name="thickness" value="{MATERIAL_THICKNESS_M[m]}"/>',
            "  </bsdf>",
        ]
    shapes = [("ground", scene.ground_material)] + [(b.name, b.material) for b in scene.boxes]
    for name, material in shapes:
        lines += [
            f'  <shape type="ply" id={quoteattr("mesh-" + name)}>',
            f'    <string name="filename" value={quoteattr(f"{mesh_dir}/{name}.ply")}/>',
            '    <boolean name="face_normals" value="true"/>',
            f'    <ref id={quoteattr("mat-" + material)} name="bsdf"/>',
            "  </shape>",
        ]
    lines.append("</scene>")
    return "\n".join(lines) + "\n"


def export_mitsuba(scene: SceneDescription, out_dir: str | os.PathLike) -> Path:
    """Write ``scene.xml`` and ``meshes/*.ply`` under ``out_dir``; returns the XML path."""
    out = Path(out_dir)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    write_ply(out / "meshes" / "ground.ply", *ground_mesh(scene.ground_size))
    for b in scene.boxes:
        write_ply(out / "meshes" / f"{b.name}.ply", *box_mesh(b))
    xml_path = out / "scene.xml"
    with atomic_path(xml_path) as tmp:
        Path(tmp).write_text(scene_xml(scene))
    return xml_path
