"""Write a face with an :class:`~fmc_pipeline.animate.Animation` as glTF 2.0 (``.glb``/``.gltf``).

The document is the one the glTF adapter writes for the face (:func:`~fmc_pipeline.io.gltf.
build_gltf`: the face's own file rewritten when it came from glTF, else a fresh one), plus one
glTF animation named ``Animation.name``:

* a ``weights`` channel on every node that draws the face's morph targets, all sharing one
  LINEAR sampler: input = ``times`` (seconds), output = F x S floats (frame-major);
* for each rotating part, a pivot node ``<part>_pivot`` (translation = the pivot, rotation
  animated by a LINEAR sampler of unit quaternions) with one child ``<part>_offset``
  (translation = minus the pivot) that adopts the glTF nodes drawing the part. Its world
  transform is therefore ``T(p) R(t) T(-p)``: the part turns about ``p`` exactly, at every time
  (with no translation channel whose linear interpolation would drift between keys). The
  head's pivot node becomes the parent of the scene's root nodes that draw the face; an eye's
  sits where the eye's nodes were, so it turns inside the turning head. At rest (no animation
  playing) every new node is the identity.

Which glTF nodes draw a part
    From the face's own glTF: the nodes whose subtrees draw exactly the part's vertices, no
    more and no fewer (an eye that is its own mesh and node, say). A part that shares a node
    (a mesh) with other vertices, or whose nodes are skinned, cannot be turned by a node
    transform: it is left out, with a warning. Fresh documents (faces from OBJ/USD) are split
    so that it can: one mesh and node per set of parts (the face, ``eye_left``, ``eye_right``),
    unless a triangle joins a part to the rest, in which case that part is left out, with a
    warning. An eye mesh that no shape moves gets no morph targets.

Writing an animated file's face again (read back, animated with another stream) reuses the pivot
nodes an earlier write made (marked ``extras.fmc_pivot``) when they still turn the same vertices
about the same point, and keeps the earlier clips; a clip name already taken gets ``_2``, ...

Nothing is clamped: weights and angles are written as the animation holds them.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from pygltflib import Animation as GltfAnimation
from pygltflib import AnimationChannel, AnimationChannelTarget, AnimationSampler, Node

from ..animate import PARTS, Animation, check_matches, matrix_to_quaternion
from ..errors import OutputError
from ..model import FaceAsset
from .gltf import GltfBuild, GltfDocument, _Decoder, _node_worlds, build_gltf
from .units import to_gltf_frame, transformed, transformed_animation


def write_animated_gltf(path: str | Path, asset: FaceAsset, animation: Animation,
                        options: Mapping[str, Any] | None = None
                        ) -> tuple[list[Path], list[str]]:
    """Write ``asset`` with ``animation`` to ``path`` atomically (module docstring); returns the
    files written and warnings (rotations that could not be written). ``options`` are the glTF
    writer's (``normal_deltas``)."""
    path = Path(path)
    check_matches(animation, asset)
    options = dict(options or {})
    warnings: list[str] = []
    frame = None if isinstance(asset.document, GltfDocument) else to_gltf_frame(asset)
    if frame is not None:  # glTF is metres, Y-up: the face and its turns go there together
        asset, animation = transformed(asset, frame), transformed_animation(animation, frame)
    parts = dict(animation.parts) if animation.rotations else {}
    if not isinstance(asset.document, GltfDocument) and parts:
        parts = _separable(asset, parts, warnings)
        pieces = _pieces(asset, parts)
        if len(pieces) > 1:
            options["pieces"] = pieces
    build = build_gltf(path, asset, options)
    if isinstance(asset.document, GltfDocument) and parts:
        skinned = [n for n in build.node_vertices if build.gltf.nodes[n].skin is not None]
        if skinned:
            warnings.append(f"the face is skinned (nodes {skinned}): its vertices follow their "
                            f"joints, not node transforms, so the rotations of "
                            f"{', '.join(parts)} are not written")
            parts = {}
    size = float(np.ptp(asset.mesh.points, axis=0).max()) or 1.0
    _Animator(build, animation, warnings, size).add(parts)
    return build.save(path), warnings


# ---------------------------------------------------------------------- fresh documents


def _separable(asset: FaceAsset, parts: dict[str, np.ndarray],
               warnings: list[str]) -> dict[str, np.ndarray]:
    """Drop the parts a triangle joins to other vertices (they cannot be a mesh of their own)."""
    triangles = asset.mesh.triangles()
    n = asset.mesh.vertex_count
    kept = dict(parts)
    for part in list(kept):
        if kept[part].size == n:
            continue
        inside = np.zeros(n, dtype=bool)
        inside[kept[part]] = True
        mixed = inside[triangles].any(axis=1) & ~inside[triangles].all(axis=1)
        if mixed.any():
            warnings.append(f"{part} rotation not written: {int(mixed.sum())} triangle(s) join "
                            f"its vertices to vertices outside it, so it cannot be a mesh of "
                            "its own that turns")
            del kept[part]
    return kept


def _pieces(asset: FaceAsset, parts: dict[str, np.ndarray]) -> list[tuple[str, np.ndarray]]:
    """One piece per distinct set of (non-whole-face) parts a vertex belongs to; the vertices in
    none first, under the face's mesh name."""
    n = asset.mesh.vertex_count
    split = [p for p in PARTS if p in parts and parts[p].size < n]
    signature = np.zeros(n, dtype=np.int64)
    for bit, part in enumerate(split):
        signature[parts[part]] |= 1 << bit
    pieces = []
    for value in np.unique(signature):
        name = "+".join(p for bit, p in enumerate(split) if value >> bit & 1) or asset.mesh.name
        pieces.append((name, np.flatnonzero(signature == value)))
    return pieces


# ---------------------------------------------------------------------- the animation


class _Animator:
    def __init__(self, build: GltfBuild, animation: Animation, warnings: list[str],
                 size: float):
        self.build, self.gltf, self.animation, self.warnings = build, build.gltf, animation, \
            warnings
        self.size = size  # the face's extent, for tolerances
        self.samplers: list[AnimationSampler] = []
        self.channels: list[AnimationChannel] = []
        self.input = build.data(animation.times, "SCALAR", bounds=True)
        self.names = {n.name for n in self.gltf.nodes if isinstance(n.name, str)}

    def add(self, parts: dict[str, np.ndarray]) -> None:
        for part in PARTS:  # the head first: the eyes' pivots then sit inside its offset node
            if part in parts:
                self.rotation(part, parts[part])
        if self.animation.shape_names and self.build.morph_nodes:
            sampler = self.sampler(self.animation.weights.reshape(-1), "SCALAR")
            for node in self.build.morph_nodes:
                self.channels.append(AnimationChannel(
                    sampler=sampler, target=AnimationChannelTarget(node=node, path="weights")))
        if not self.channels:
            raise OutputError("nothing to animate: the face has no blendshapes and no part "
                              "turns", field="animation")
        taken = {a.name for a in self.gltf.animations or []}
        name, k = self.animation.name, 2
        while name in taken:  # an earlier clip keeps its name: the rewrite is lossless
            name, k = f"{self.animation.name}_{k}", k + 1
        self.gltf.animations.append(GltfAnimation(name=name,
                                                  channels=self.channels,
                                                  samplers=self.samplers))

    def sampler(self, values: np.ndarray, kind: str) -> int:
        self.samplers.append(AnimationSampler(input=self.input, interpolation="LINEAR",
                                              output=self.build.data(values, kind)))
        return len(self.samplers) - 1

    def unique(self, name: str) -> str:
        candidate, k = name, 2
        while candidate in self.names:
            candidate, k = f"{name}_{k}", k + 1
        self.names.add(candidate)
        return candidate

    # -- the node hierarchy

    def _roots(self) -> list[int]:
        gltf = self.gltf
        if gltf.scene is not None:
            return list(gltf.scenes[gltf.scene].nodes or [])
        children = {c for node in gltf.nodes for c in node.children or []}
        return [i for i in range(len(gltf.nodes)) if i not in children]

    def _parents(self) -> dict[int, int | None]:
        parents: dict[int, int | None] = {r: None for r in self._roots()}
        for i, node in enumerate(self.gltf.nodes):
            for child in node.children or []:
                parents[child] = i
        return parents

    def _subtree_vertices(self) -> dict[int, np.ndarray | None]:
        """node -> every face vertex its subtree draws (nodes of the default scene); None when
        the subtree also draws a mesh that is not part of the face (it must not turn)."""
        out: dict[int, np.ndarray | None] = {}
        empty = np.zeros(0, dtype=np.int64)

        def visit(index: int) -> np.ndarray | None:
            node = self.gltf.nodes[index]
            own = [self.build.node_vertices.get(index, empty)]
            own += [visit(c) for c in node.children or []]
            foreign = node.mesh is not None and index not in self.build.node_vertices
            out[index] = None if foreign or any(o is None for o in own) else \
                np.unique(np.concatenate(own))
            return out[index]

        for root in self._roots():
            visit(root)
        return out

    def _cover(self, vertices: np.ndarray) -> list[int] | None:
        """The topmost nodes whose subtrees draw only ``vertices``, if together they draw all."""
        sub, parents = self._subtree_vertices(), self._parents()
        wanted = set(vertices.tolist())

        def inside(node: int) -> bool:
            return sub[node] is not None and sub[node].size > 0 \
                and set(sub[node].tolist()) <= wanted

        chosen = [n for n in sub if inside(n)
                  and (parents.get(n) is None or not inside(parents[n]))]
        drawn = np.unique(np.concatenate([sub[n] for n in chosen])) if chosen else []
        return chosen if len(drawn) == len(wanted) else None

    def _existing_pivot(self, part: str, vertices: np.ndarray,
                        worlds: dict[int, np.ndarray]) -> tuple[int, np.ndarray] | None:
        """A pivot node an earlier write made for ``part`` (extras ``fmc_pivot``) that still
        turns exactly ``vertices`` about the same point: (node, its parent's world matrix)."""
        sub, parents = self._subtree_vertices(), self._parents()
        for index, node in enumerate(self.gltf.nodes):
            extras = node.extras if isinstance(node.extras, dict) else {}
            if extras.get("fmc_pivot") != part or sub.get(index) is None \
                    or node.matrix is not None \
                    or node.rotation not in (None, [0, 0, 0, 1]) or node.scale not in \
                    (None, [1, 1, 1]) or not np.array_equal(sub[index], np.unique(vertices)):
                continue
            parent = parents.get(index)
            world = np.eye(4) if parent is None else worlds[parent]
            at = world @ np.append(node.translation or [0, 0, 0], 1.0)
            if np.abs(at[:3] - self.animation.pivots[part]).max() <= 1e-5 * self.size:
                return index, world
        return None

    def rotation(self, part: str, vertices: np.ndarray) -> None:
        worlds = dict(_node_worlds(_Decoder(self.gltf, (), "(output)")))
        reuse = self._existing_pivot(part, vertices, worlds)
        if reuse is not None:
            frame = _similarity_frame(reuse[1][:3, :3])
            if frame is not None:
                self._channel(reuse[0], part, frame)
                return
        nodes = self._cover(vertices)
        if nodes is None:
            self.warnings.append(
                f"{part} rotation not written: no set of glTF nodes draws exactly its "
                f"{vertices.size} vertices (it shares a mesh with other vertices); give it a "
                "mesh and node of its own")
            return
        parents = self._parents()
        groups: dict[int | None, list[int]] = {}
        for node in nodes:
            groups.setdefault(parents.get(node), []).append(node)
        for parent, members in groups.items():
            world = np.eye(4) if parent is None else worlds[parent]
            frame = _similarity_frame(world[:3, :3])
            if frame is None:
                self.warnings.append(f"{part} rotation not written: the parent node {parent} "
                                     "of its nodes scales unevenly or shears, so a rotation "
                                     "in the face's space is not a rotation below it")
                continue
            self._wrap(part, parent, members, world, frame)

    def _wrap(self, part: str, parent: int | None, members: list[int], world: np.ndarray,
              frame: np.ndarray) -> None:
        pivot = (np.linalg.inv(world) @ np.append(self.animation.pivots[part], 1.0))[:3]
        nodes = self.gltf.nodes
        offset = len(nodes)
        nodes.append(Node(name=self.unique(f"{part}_offset"), translation=_floats(-pivot),
                          children=list(members)))
        nodes.append(Node(name=self.unique(f"{part}_pivot"), translation=_floats(pivot),
                          children=[offset], extras={"fmc_pivot": part}))
        holder = offset + 1
        lists = [scene.nodes for scene in self.gltf.scenes or []] if parent is None \
            else [nodes[parent].children]
        for children in lists:
            if children is None or not set(members) & set(children):
                continue
            at = min(children.index(m) for m in members if m in children)
            kept = [c for c in children if c not in members]
            kept.insert(min(at, len(kept)), holder)
            children[:] = kept
        self._channel(holder, part, frame)

    def _channel(self, node: int, part: str, frame: np.ndarray) -> None:
        """The rotation channel of a pivot node whose parent's axes are ``frame``."""
        local = frame.T @ self.animation.rotations[part] @ frame
        quaternions = matrix_to_quaternion(local)
        for k in range(1, len(quaternions)):  # shortest path between keys
            if np.dot(quaternions[k], quaternions[k - 1]) < 0:
                quaternions[k] = -quaternions[k]
        sampler = self.sampler(quaternions, "VEC4")
        self.channels.append(AnimationChannel(
            sampler=sampler, target=AnimationChannelTarget(node=node, path="rotation")))


def _similarity_frame(linear: np.ndarray) -> np.ndarray | None:
    """The orthogonal matrix Q of ``linear = s Q`` (uniform scale s > 0), or None."""
    det = np.linalg.det(linear)
    if not np.isfinite(det) or abs(det) < 1e-300:
        return None
    q = linear / abs(det) ** (1 / 3)
    if np.abs(q.T @ q - np.eye(3)).max() > 1e-6:
        return None
    return q


def _floats(values: np.ndarray) -> list[float]:
    return [float(v) for v in values]


__all__ = ["write_animated_gltf"]
