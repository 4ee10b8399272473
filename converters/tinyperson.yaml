name: tinyperson
title: TinyPerson
format: coco_json
modality: rgb
splits: [train, test]
layout:
  description: |
    SOURCE is tiny_set/ as extracted from tiny_set.zip:
      annotations/tiny_set_{split}.json
      {split}/labeled_images/*.jpg, {split}/pure_bg_images/*.jpg (file_name holds the sub-folder)
    Use the non-corner json: corner files repeat file names with tile coordinates.
  annotations: ["annotations/tiny_set_{split}.json", "tiny_set_{split}.json"]
  images: ["{split}"]
classes:
  person: [sea_person, earth_person, person]
ignore_when:
  # pycocotools reads only iscrowd, so every TinyPerson flag becomes an iscrowd box.
  - {field: ignore, equals: true}
  - {field: uncertain, equals: true}
  - {field: logo, equals: true}
  - {field: in_dense_image, equals: true}
licence: "TinyPerson terms of use: research only, redistribution restricted"
citation: "Yu et al., Scale Match for Tiny Person Detection, WACV 2020"
homepage: https://github.com/ucas-vg/PointTinyBenchmark
notes: |
  Boxes are sub-pixel floats and are never rounded. Positives are boxes with none of the
  ignore / uncertain / logo / in_dense_image flags set.
