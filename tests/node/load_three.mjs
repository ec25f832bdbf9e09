// Parse a .glb with three.js's GLTFLoader in plain Node and print what it made of the morph
// targets as JSON: {"meshes": [{name, vertexCount, morphTargetDictionary, morphTargetCount,
// morphNormalCount, morphTargetInfluences, morphPositions?}]}. With --values, morphPositions
// holds each target's position deltas (flat arrays), to compare decoded data.
// Usage: node load_three.mjs FILE.glb [--values]
import { readFile } from "node:fs/promises";

// GLTFLoader reads `self.URL` when it meets images; Node has URL but no `self`. Textures still
// cannot decode without a DOM: their errors go to stderr and geometry loads regardless.
globalThis.self ??= globalThis;

const { GLTFLoader } = await import("three/examples/jsm/loaders/GLTFLoader.js");

const [file, flag] = process.argv.slice(2);
if (!file) {
  console.error("usage: node load_three.mjs FILE.glb [--values]");
  process.exit(2);
}
const bytes = await readFile(file);
const data = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
const gltf = await new GLTFLoader().parseAsync(data, "");

const meshes = [];
gltf.scene.traverse((object) => {
  if (!object.isMesh) return;
  const morph = object.geometry.morphAttributes;
  const entry = {
    name: object.name,
    vertexCount: object.geometry.attributes.position.count,
    morphTargetDictionary: object.morphTargetDictionary ?? {},
    morphTargetCount: (morph.position ?? []).length,
    morphNormalCount: (morph.normal ?? []).length,
    morphTargetInfluences: object.morphTargetInfluences ?? [],
  };
  if (flag === "--values") entry.morphPositions = (morph.position ?? []).map((a) => Array.from(a.array));
  meshes.push(entry);
});
process.stdout.write(JSON.stringify({ meshes }) + "\n");
