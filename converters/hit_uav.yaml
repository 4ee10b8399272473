name: hit_uav
title: HIT-UAV (normal_json, axis-aligned boxes)
format: coco_json
modality: thermal
splits: [train, val, test]
layout:
  description: |
    SOURCE is the normal_json/ folder:
      annotations/{split}.json   (COCO-like: 'annotation' key, 'filename', 0-based category ids)
      {split}/<scenario>_<altitude>_<perspective>_<weather>_<id>.jpg
  annotations: ["annotations/{split}.json", "annotations/instances_{split}.json", "{split}.json"]
  images: ["{split}", "images/{split}"]
classes:
  person: [Person]
  ignore: [DontCare]
metadata:
  filename_pattern: "^(?P<time_of_day>[01])_(?P<altitude_m>\\d+)_(?P<gimbal_pitch_deg>\\d+)_(?P<weather>[01])_\\d+"
  values:
    time_of_day: {"0": day, "1": night}
    weather: {"0": sunny, "1": rainy}
licence: CC BY 4.0
citation: "Suo et al., HIT-UAV: A high-altitude infrared thermal dataset for Unmanned Aerial Vehicle-based object detection, Scientific Data 2023"
homepage: https://github.com/suojiashun/HIT-UAV-Infrared-Thermal-Dataset
notes: |
  Person is category 0; DontCare (4) becomes iscrowd; Car, Bicycle and OtherVehicle are dropped.
  The perspective field of the file name is the camera angle, 90 = nadir (gimbal_pitch_deg).
  The oriented (rotate_json) variant is not a person-detector source; use normal_json.
