name: coco_person
title: COCO 2017 instances, person boxes only
format: coco_json
modality: rgb
splits: [train2017, val2017]
layout:
  description: |
    SOURCE is the COCO root:
      annotations/instances_{split}.json
      {split}/<12-digit id>.jpg
  annotations: ["annotations/instances_{split}.json"]
  images: ["{split}", "images/{split}"]
classes:
  person: [person]
licence: CC BY 4.0 (annotations); images under their Flickr licences
citation: "Lin et al., Microsoft COCO: Common Objects in Context, ECCV 2014"
homepage: https://cocodataset.org
notes: |
  Only category 'person' is kept; crowd annotations stay iscrowd 1. area becomes w*h of the box
  (the person format has no masks), so COCO's small/medium/large split can shift slightly.
