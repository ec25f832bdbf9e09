# The production case with known answers (benchmarks/head.py): ICT's face (the shipped sample)
# cloned onto ICT FaceKit's full head with every one of its 17 parts remeshed to 60 % and the
# whole smoothly warped, plus a static hat. Paths are relative to this file. Make the target,
# clone, and render the README's picture grid:
#   python -m benchmarks.head --export out/head_case
#   fmc-pipeline run configs/head.yaml
#   fmc-pipeline preview configs/sample/ict_face.glb out/head_case/head.glb \
#     --shapes jawOpen,eyeBlink_L,mouthFunnel,mouthClose -o docs/images/avatar_grid.png
# Skin (cloned; what has no honest surface on the source takes the interior extension): Face,
# HeadNeck, MouthSocket, EyeSocketLeft/Right, GumsTongue. cloning.interior and cloning.contact
# are on by default (docs/decisions/007, 008, 014).
version: 1
source:
  path: sample/ict_face.glb              # ICT face region + eyeballs, 53 shapes
  landmarks: sample/ict_face.landmarks.json
target:
  path: ../out/head_case/head.obj
  landmarks: ../out/head_case/head.landmarks.json
parts:
  # the sample's eyeballs: vertices 9409..10978 (+X, the face's left) and 10979..12548
  - {name: EyeballLeft, source: ["9409:10979"], target: [EyeballLeft]}
  - {name: EyeballRight, source: ["10979:12549"], target: [EyeballRight]}
  - {name: Teeth, target: [Teeth]}       # rigid, no source part: tooth by tooth, on its side
  - {name: LacrimalFluidLeft, target: [LacrimalFluidLeft], role: follow}
  - {name: LacrimalFluidRight, target: [LacrimalFluidRight], role: follow}
  - {name: EyeBlendLeft, target: [EyeBlendLeft], role: static}     # ICT's shapes never move them
  - {name: EyeBlendRight, target: [EyeBlendRight], role: static}
  - {name: EyeOcclusionLeft, target: [EyeOcclusionLeft], role: follow}
  - {name: EyeOcclusionRight, target: [EyeOcclusionRight], role: follow}
  - {name: EyelashesLeft, target: [EyelashesLeft], role: follow}
  - {name: EyelashesRight, target: [EyelashesRight], role: follow}
  - {name: Hat, target: [Hat], role: static}
outputs:
  - path: ../out/head_case/head.glb
report: ../out/head_case/head.report.json
