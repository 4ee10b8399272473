name: vtsar
title: VTSaR (visible-thermal search and rescue)
format: coco_json
status: presumed
modality: rgb
splits: [train, val, test]
layout:
  description: |
    PRESUMED layout: the VTSaR archive's format is not publicly documented. This card assumes
    a COCO json per split and paired visible/ and infrared/ folders sharing file names:
      annotations/{split}.json
      {split}/visible/, {split}/infrared/
    Inspect the archive first; if it differs, use 'convert generic' or copy this card and edit it.
  annotations: ["annotations/{split}.json", "{split}.json"]
  images: ["{split}/visible", "{split}"]
classes:
  person: [person, people, human]
licence: "See the project README"
citation: "Aerial Person Detection for Search and Rescue: Survey and Benchmarks (VTSaR)"
homepage: https://github.com/zxq309/VTSaR
notes: |
  AS-VTSaR holds synthetic mosaics and fused images: keep them out of test sets.
