name: seadronessee
title: SeaDronesSee Object Detection v2
format: coco_json
modality: rgb
splits: [train, val]
layout:
  description: |
    SOURCE is the dataset root:
      annotations/instances_{split}.json
      images/{split}/<id>.jpg
    SOURCE may also be the json file itself, with --images-root for the images.
  annotations: ["annotations/instances_{split}.json", "instances_{split}.json"]
  images: ["images/{split}", "{split}"]
classes:
  person: [swimmer]
  ignore: [ignored]
metadata:
  fields:
    # DJI video frames and Trinity stills name these differently; gimbal 90 = straight down.
    altitude_m: ["meta.height_above_takeoff(meter)", "meta.altitude"]
    gimbal_pitch_deg: ["meta.gimbal_pitch(degrees)", "meta.gimbal_pitch"]
    drone: ["source.drone"]
licence: CC0 1.0
citation: "Varga et al., SeaDronesSee: A Maritime Benchmark for Detecting Humans in Open Water, WACV 2022"
homepage: https://github.com/Ben93kie/SeaDronesSee
notes: |
  Only swimmer (1) is a person; boats, jetskis, buoys and life-saving appliances are dropped.
  Category 0 "ignored" (none in public val) becomes iscrowd. The plain jsons have no iscrowd:
  every output annotation gets one. images[].meta is null for some images.
