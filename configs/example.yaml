# The shipped sample: clone ICT FaceKit's 53 ARKit-style blendshapes onto the MediaPipe canonical
# face. Paths are relative to this file. Run: fmc-pipeline run configs/example.yaml
version: 1
source:
  path: sample/ict_face.glb              # ICT face region + eyeballs, 53 shapes (tools/make_sample.py)
  landmarks: sample/ict_face.landmarks.json
target:
  # The MediaPipe face (sample/mediapipe_face.obj) as a USD asset whose mesh carries its feature
  # points (fmc:landmarks:*), so no landmarks file is named here.
  path: sample/mediapipe_face.usda
parts:
  # ICT's eyeballs are vertices 9409.. of the sample; the MediaPipe face has no eyes, so they are
  # kept out of the skin fit and their motion is not cloned.
  - name: eyes
    source: ["9409:12549"]
outputs:
  - path: ../out/mediapipe_face.glb                 # glTF 2.0, one morph target per shape
  - path: ../out/mediapipe_face.usda                # a standalone UsdSkel stage
  - path: ../out/mediapipe_face.shapes.usda         # a layer over the target asset: only the
    options: {mode: layer}                          # blendshape opinions; the asset is untouched
report: ../out/mediapipe_face.report.json
