name: coco_keypoints
title: COCO 2017 person keypoints
format: coco_json
modality: rgb
pose: true
splits: [train2017, val2017]
layout:
  description: |
    SOURCE is the COCO root:
      annotations/person_keypoints_{split}.json
      {split}/<12-digit id>.jpg
  annotations: ["annotations/person_keypoints_{split}.json"]
  images: ["{split}", "images/{split}"]
classes:
  person: [person]
licence: CC BY 4.0 (annotations); images under their Flickr licences
citation: "Lin et al., Microsoft COCO: Common Objects in Context, ECCV 2014"
homepage: https://cocodataset.org
notes: |
  Keypoints are copied 1:1 (the target order); num_keypoints is recomputed as the count of v > 0.
  area becomes w*h of the box, not the mask area, which makes OKS slightly more lenient.
