"""Blender's Surface Deform doing a whole clone in one process: the peer of ``fmc-pipeline run``.

    <venv-with-bpy>/bin/python benchmarks/blender_whole_run.py SOURCE.glb TARGET.obj OUT.glb

Imports the source GLB (its shape keys) and the target OBJ, binds a Surface Deform modifier on
the target to the source at rest, then for each source shape key sets it to 1 alone, reads the
evaluated target and stores it as a shape key of a plain copy of the target, and exports that
copy (with its shape keys as morph targets) as a GLB. Timed from outside as a whole process, like
``fmc-pipeline run`` (benchmarks/whole_run.py). The benchmark's targets lie where the source does
(ICT's own surface remeshed or warped), so no alignment is made. Uses only bpy and Blender's numpy.
"""

from __future__ import annotations

import sys

import numpy as np


def _only_mesh(bpy, before: set) -> object:
    new = [o for o in bpy.context.scene.objects if o.name not in before and o.type == "MESH"]
    if len(new) != 1:
        raise RuntimeError(f"expected one mesh object from the import, got {len(new)}")
    return new[0]


def _points(bpy, obj, evaluated: bool) -> np.ndarray:
    if evaluated:
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        obj = obj.evaluated_get(depsgraph)
    out = np.empty(3 * len(obj.data.vertices), dtype=np.float32)
    obj.data.vertices.foreach_get("co", out)
    return out


def main(argv) -> int:
    import bpy

    source_file, target_file, out_file = argv[1:4]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    names = set(o.name for o in bpy.context.scene.objects)
    bpy.ops.import_scene.gltf(filepath=source_file)
    source = _only_mesh(bpy, names)
    names = set(o.name for o in bpy.context.scene.objects)
    bpy.ops.wm.obj_import(filepath=target_file)
    target = _only_mesh(bpy, names)
    keys = [k for k in source.data.shape_keys.key_blocks if k.name != "Basis"] \
        if source.data.shape_keys else []
    if not keys:
        raise RuntimeError("the source has no shape keys")

    clone = target.copy()
    clone.data = target.data.copy()
    bpy.context.scene.collection.objects.link(clone)
    clone.shape_key_add(name="Basis", from_mix=False)

    modifier = target.modifiers.new("surface_deform", "SURFACE_DEFORM")
    modifier.target = source
    bpy.context.view_layer.objects.active = target
    with bpy.context.temp_override(object=target, active_object=target):
        bpy.ops.object.surfacedeform_bind(modifier=modifier.name)
    _points(bpy, target, True)  # the bind happens on this evaluation
    if not modifier.is_bound:
        raise RuntimeError("Surface Deform did not bind")
    for key in keys:
        key.value = 0.0
    for key in keys:
        key.value = 1.0
        moved = _points(bpy, target, True)
        key.value = 0.0
        clone.shape_key_add(name=key.name, from_mix=False).data.foreach_set("co", moved)

    bpy.ops.object.select_all(action="DESELECT")
    clone.select_set(True)
    bpy.context.view_layer.objects.active = clone
    bpy.ops.export_scene.gltf(filepath=out_file, export_format="GLB", use_selection=True,
                              export_morph=True, export_morph_normal=True, export_apply=False)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
