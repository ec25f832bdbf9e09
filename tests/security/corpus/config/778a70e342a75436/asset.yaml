version: 1
source: {path: in/src.obj, landmarks: in/src.json}
target: {path: in/tgt.obj, landmarks: in/tgt.json}
outputs: [{path: out/f.glb}]
report: "\ud950\udc7e"
