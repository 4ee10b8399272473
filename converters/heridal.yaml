name: heridal
title: HERIDAL
format: voc_xml
modality: rgb
splits: [train, test]
layout:
  description: |
    SOURCE is one split folder of the original release, e.g. heridal/testImages/:
      <name>.JPG
      labels/<name>.xml     (Pascal VOC, integer xyxy)
    AIR's VOC repackaging (Annotations/, JPEGImages/) is accepted too.
  annotations: ["labels/*.xml", "Annotations/*.xml"]
  images: [".", "JPEGImages"]
  image_exts: [".jpg", ".jpeg", ".png"]
  split_list: "ImageSets/Main/{split}.txt"
classes:
  person: [human, person]
metadata:
  # Terrain / region code between underscores, e.g. test_MED_0004.jpg.
  filename_pattern: "_(?P<region>[A-Za-z]{2,3})_"
licence: CC BY 3.0
citation: "Bozic-Stulic, Marusic, Gotovac, Deep Learning Approach in Aerial Imagery for Supporting Land Search and Rescue Missions, IJCV 2019"
homepage: http://ipsar.fesb.unist.hr/HERIDAL%20database.html
notes: |
  The original class is "human", AIR's copy writes "person": both are persons. Image extensions
  match case-insensitively (.JPG in the original). VOC boxes are read as 0-based, exclusive max
  (w = xmax - xmin), the same rule as every VOC source here.
