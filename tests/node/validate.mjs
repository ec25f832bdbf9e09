// Run the Khronos glTF validator on one .gltf/.glb file and print its JSON report on stdout.
// Usage: node validate.mjs FILE   (external .bin/images are resolved next to FILE)
import { readFile } from "node:fs/promises";
import path from "node:path";
import validator from "gltf-validator";

const file = process.argv[2];
if (!file) {
  console.error("usage: node validate.mjs FILE.gltf|FILE.glb");
  process.exit(2);
}
const fullpath = path.resolve(file);
const data = await readFile(fullpath);
const report = await validator.validateBytes(new Uint8Array(data), {
  uri: path.basename(fullpath),
  maxIssues: 0,
  writeTimestamp: false,
  externalResourceFunction: async (uri) =>
    new Uint8Array(await readFile(path.resolve(path.dirname(fullpath), decodeURIComponent(uri)))),
});
process.stdout.write(JSON.stringify(report, null, 2) + "\n");
