version: 1
source: {path: in/src.obj, landmarks: in/src.json}
target: {path: in/tgt.obj, landmarks: in/tgt.json}
outputs: [{path: out/f.glb}]
report: "\udab8\udd2c\u0012\ud8c5\udd75"
