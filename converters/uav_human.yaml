name: uav_human
title: UAV-Human pose estimation subset
format: coco_json
status: presumed
modality: rgb
pose: true
splits: [train, test]
layout:
  description: |
    PRESUMED layout: the per-frame pose annotation format of UAV-Human is not publicly
    documented. This card assumes COCO person-keypoints json (the keypoint order is COCO-17):
      annotations/person_keypoints_{split}.json   or   {split}.json
      {split}/  or  images/{split}/
    Inspect the archive first; if it differs, write a card of your own from this one.
  annotations: ["annotations/person_keypoints_{split}.json", "annotations/{split}.json", "{split}.json"]
  images: ["{split}", "images/{split}", "images"]
classes:
  person: [person]
licence: "UAV-Human terms (research use, on request)"
citation: "Li et al., UAV-Human: A Large Benchmark for Human Behavior Understanding with Unmanned Aerial Vehicles, CVPR 2021"
homepage: https://github.com/sutdcv/UAV-Human
notes: |
  Keypoints keep the COCO-17 order the toolkit documents (graph.py).
