version: 1
source: {path: in/src.obj, landmarks: in/src.json}
target: {path: in/tgt.obj, landmarks: in/tgt.json}
outputs: [{path: out/f.glb}]
report: "\u0085\udba1\udc48\u00d1"
