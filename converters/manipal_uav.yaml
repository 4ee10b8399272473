name: manipal_uav
title: Manipal-UAV Person Dataset
format: yolo_txt
modality: rgb
splits: [train, val, test]
layout:
  description: |
    SOURCE is one split folder. The public excerpt ships
      Test Labels/<name>.txt    (class cx cy w h, normalised)
      Test Samples/<name>.png
    and generic YOLO trees (labels/, images/) are accepted too. Image sizes come from the
    image headers (1280x720 per the README), never assumed.
  annotations: ["labels/*.txt", "* Labels/*.txt", "*.txt"]
  images: ["images", "* Samples", "."]
  image_exts: [".png", ".jpg", ".jpeg"]
classes:
  person: ["0", person]
metadata:
  filename_pattern: "^(?P<time_of_day>lowlight_)?(?P<altitude_m>\\d+)_"
  values:
    time_of_day: {"lowlight_": low_light}
reader_options:
  class_names: [person]
licence: "Academic use only (distributed on request)"
citation: "Akshatha et al., Manipal-UAV person detection dataset: A step towards benchmarking dataset and algorithms for small object detection, ISPRS J. P&RS 2023"
homepage: https://github.com/Akshathakrbhat/Manipal-UAV-Person-Dataset
notes: |
  The leading number of the file name is the flight altitude in metres. "lowlight_" frames get
  time_of_day low_light. Folder names hold spaces; patterns are glob-quoted accordingly.
