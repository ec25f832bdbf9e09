// Parse a .glb with three.js's GLTFLoader in plain Node and print what it made of the animations
// as JSON: {"animations": [{name, duration, tracks: [{name, type, keyframes, valueSize}]}]}.
// With --at T1,T2,... it also plays the first animation with an AnimationMixer, and for each
// time prints every mesh's vertices in world space as three.js poses them (morph targets
// applied on the CPU by Mesh.getVertexPosition, node transforms by matrixWorld):
// "poses": [{time, meshes: [{name, positions: [x0, y0, z0, x1, ...]}]}], meshes in scene order.
// Usage: node load_three_animation.mjs FILE.glb [--at 0,0.5,1.25]
import { readFile } from "node:fs/promises";

globalThis.self ??= globalThis; // see load_three.mjs

const THREE = await import("three");
const { GLTFLoader } = await import("three/examples/jsm/loaders/GLTFLoader.js");

const [file, flag, times] = process.argv.slice(2);
if (!file || (flag && (flag !== "--at" || !times))) {
  console.error("usage: node load_three_animation.mjs FILE.glb [--at T1,T2,...]");
  process.exit(2);
}
const bytes = await readFile(file);
const data = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
const gltf = await new GLTFLoader().parseAsync(data, "");

const animations = gltf.animations.map((clip) => ({
  name: clip.name,
  duration: clip.duration,
  tracks: clip.tracks.map((track) => ({
    name: track.name,
    type: track.ValueTypeName,
    keyframes: track.times.length,
    valueSize: track.getValueSize(),
  })),
}));

const poses = [];
if (flag === "--at") {
  const mixer = new THREE.AnimationMixer(gltf.scene);
  mixer.clipAction(gltf.animations[0]).play();
  const vertex = new THREE.Vector3();
  for (const time of times.split(",").map(Number)) {
    mixer.setTime(time);
    gltf.scene.updateMatrixWorld(true);
    const meshes = [];
    gltf.scene.traverse((object) => {
      if (!object.isMesh) return;
      const count = object.geometry.attributes.position.count;
      const positions = new Array(3 * count);
      for (let i = 0; i < count; i++) {
        object.getVertexPosition(i, vertex).applyMatrix4(object.matrixWorld);
        positions[3 * i] = vertex.x;
        positions[3 * i + 1] = vertex.y;
        positions[3 * i + 2] = vertex.z;
      }
      meshes.push({ name: object.name, positions });
    });
    poses.push({ time, meshes });
  }
}
process.stdout.write(JSON.stringify({ animations, poses }) + "\n");
