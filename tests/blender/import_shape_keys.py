"""Run in Blender's Python (the bpy module): import files as a user would, print JSON.

    python import_shape_keys.py FILE [FILE ...]

Each file goes into an empty scene through Blender's own importer for its suffix (default
options): ``bpy.ops.wm.usd_import`` for .usd/.usda/.usdc/.usdz, ``bpy.ops.import_scene.gltf``
for .glb/.gltf. Printed, on one line starting ``FMC-JSON``: ``{file: {"result": ..., "meshes":
[...]}}`` where each mesh is ``{"name", "vertices", "matrix_world" (4x4 rows), "basis" (N x 3),
"shape_keys": {name: deltas (N x 3, key block coordinates minus the basis)}}`` in Blender's mesh
(object-local) space; the glTF importer has already turned the coordinates Z-up, the USD
importer puts the turn in the object's matrix.
"""

import json
import sys
from pathlib import Path

import bpy
import numpy as np

IMPORTERS = {".usd": "usd", ".usda": "usd", ".usdc": "usd", ".usdz": "usd",
             ".glb": "gltf", ".gltf": "gltf"}


def meshes() -> list[dict]:
    out = []
    for obj in bpy.data.objects:
        if obj.type != "MESH":
            continue
        mesh = obj.data
        n = len(mesh.vertices)
        basis = np.empty(n * 3, dtype=np.float64)
        mesh.vertices.foreach_get("co", basis)
        keys = {}
        if mesh.shape_keys is not None:
            reference = mesh.shape_keys.reference_key
            ref = np.empty(n * 3, dtype=np.float64)
            reference.data.foreach_get("co", ref)
            for block in mesh.shape_keys.key_blocks:
                if block == reference:
                    continue
                co = np.empty(n * 3, dtype=np.float64)
                block.data.foreach_get("co", co)
                keys[block.name] = (co - ref).reshape(-1, 3).tolist()
        out.append({"name": obj.name, "vertices": n,
                    "matrix_world": [list(row) for row in obj.matrix_world],
                    "basis": basis.reshape(-1, 3).tolist(), "shape_keys": keys})
    return out


def main(paths: list[str]) -> None:
    report = {}
    for path in paths:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        if IMPORTERS[Path(path).suffix.lower()] == "usd":
            result = bpy.ops.wm.usd_import(filepath=path)
        else:
            result = bpy.ops.import_scene.gltf(filepath=path)
        report[path] = {"result": sorted(result), "meshes": meshes()}
    sys.stdout.write("FMC-JSON " + json.dumps(report) + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    main(sys.argv[1:])
