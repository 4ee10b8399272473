# The bundled sample: six small sources in their native formats (flypose_data/sample/).
#   flypose-data build recipes/sample.yaml -o build/sample
name: sample
description: Merged training set and per-source test sets from the bundled sample.
sources:
  - card: visdrone
    splits:
      train: {root: "@sample/visdrone/train"}
      val: {root: "@sample/visdrone/val"}
    repeat: 2
    filters: {min_box_side: 4}
  - card: seadronessee
    root: "@sample/seadronessee"
    splits: [train, val]
  - card: heridal
    splits:
      train: {root: "@sample/heridal/trainImages"}
      test: {root: "@sample/heridal/testImages"}
  - card: manipal_uav
    splits:
      train: {root: "@sample/manipal_uav/train"}
      test: {root: "@sample/manipal_uav/test"}
    filters: {background: drop}
  - card: hit_uav
    root: "@sample/hit_uav"
    splits: [train, val]
    filters: {modality: [thermal]}
  - card: coco_keypoints
    root: "@sample/coco_keypoints"
    splits: [val2017]
outputs:
  train:
    include: [visdrone:train, seadronessee:train, heridal:train, manipal_uav:train, hit_uav:train]
  test-visdrone:
    include: [visdrone:val]
  test-aerial:
    include: [seadronessee:val, heridal:test, manipal_uav:test, hit_uav:val]
  test-pose:
    include: [coco_keypoints:val2017]
