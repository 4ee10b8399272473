name: visdrone
title: VisDrone2019-DET
format: visdrone_txt
modality: rgb
splits: [train, val, test-dev]
layout:
  description: |
    SOURCE is one split folder as shipped, e.g. VisDrone2019-DET-val/:
      images/<stem>.jpg
      annotations/<stem>.txt   (x,y,w,h,score,category,truncation,occlusion per line)
    Image sizes are not in the labels: they are read from the JPEG headers.
  annotations: ["annotations/*.txt"]
  images: ["images"]
  image_exts: [".jpg", ".jpeg", ".png"]
classes:
  person: [pedestrian, people]
  ignore: [ignored regions]
ignore_when:
  # In VisDrone ground truth the score column is an evaluation flag: 0 = ignored box.
  - {field: score, equals: 0}
licence: "VisDrone licence: academic, non-commercial use (see homepage)"
citation: "Zhu et al., Detection and Tracking Meet Drones Challenge, IEEE TPAMI 2021"
homepage: https://github.com/VisDrone/VisDrone-Dataset
notes: |
  Category 0 ("ignored regions") becomes an iscrowd box; pedestrian (1) and people (2) are
  persons; a person row with score 0 is a don't-care box. Everything else is dropped as
  non_person_class. Zero-height boxes (real, in train) are dropped as degenerate_box.
