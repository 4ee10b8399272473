name: hit_uav_xml
title: HIT-UAV (normal_xml, Pascal VOC)
format: voc_xml
modality: thermal
splits: [train, val, trainval, test]
layout:
  description: |
    SOURCE is the normal_xml/ folder:
      Annotations/<name>.xml
      JPEGImages/<name>.jpg
      ImageSets/Main/{split}.txt   (stems of the split; used when present)
  annotations: ["Annotations/*.xml"]
  images: ["JPEGImages"]
  split_list: "ImageSets/Main/{split}.txt"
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
  xmax = x + w (exclusive), matching the json boxes exactly. Gives the same boxes as hit_uav.
