name: vtuav_det
title: VTUAV-det (RGBT tiny person detection)
format: coco_json
modality: thermal
splits: [train, val]
layout:
  description: |
    SOURCE is VTUAV-det/:
      train_ir.json, val_ir.json        (COCO; boxes drawn on the thermal frames)
      train/thermal/, train/visible/    (same file names in both)
      test/thermal/, test/visible/      (val_ir.json uses the test/ images)
    For the visible frames pass --images-root VTUAV-det/<split>/visible (boxes are IR-aligned).
  annotations: ["{split}_ir.json"]
  images: ["{split}/thermal", "test/thermal"]
classes:
  person: [person]
ignore_when:
  - {field: ignore, equals: true}
licence: "See the project page (research use)"
citation: "Zhang et al., Drone-based RGBT tiny person detection, ISPRS J. P&RS 2023"
homepage: https://nnnnerd.github.io/RGBTDronePerson/
notes: |
  Standard COCO semantics: iscrowd boxes stay iscrowd; 'ignore: true' boxes become iscrowd too
  (the authors' loader skips them for training).
