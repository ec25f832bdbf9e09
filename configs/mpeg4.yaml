# The MPEG-4 sample: make the MPEG-4 morph targets on the ICT face (every low-level FAP that
# deforms it, 14 visemes, 6 expressions; docs/mpeg4-shapes.md) from ICT's own rig (decision
# 010), clone them onto the MediaPipe face, and write it with FAP-named blendshapes that
# `fmc-pipeline animate` can drive from a FAP stream.
# Run: fmc-pipeline run configs/mpeg4.yaml
version: 1
source:
  path: sample/ict_face.glb
  landmarks: sample/ict_face.landmarks.json
  synthesize: {from: auto}               # the shapes are made, not read: solved from ICT's own
                                         # 53 ARKit shapes (its rig; `true` = synthesized bumps)
target:
  path: sample/mediapipe_face.usda       # feature points stored on the asset
parts:
  - name: eyes                           # ICT's eyeballs: not skin, and MediaPipe has none
    source: ["9409:12549"]
outputs:
  - path: ../out/mediapipe_mpeg4.glb
  - path: ../out/mediapipe_mpeg4.usda
report: ../out/mediapipe_mpeg4.report.json
