# FlyPose detector, stage 1: VisDrone alone.
# Roots are relative to this file; put (or symlink) the datasets under data/ beside recipes/.
name: flypose-det-visdrone
description: RT-DETRv2-S stage 1 training set (VisDrone2019-DET train) and the VisDrone test sets.
sources:
  - card: visdrone
    splits:
      train: {root: ../data/VisDrone2019-DET-train}
      val: {root: ../data/VisDrone2019-DET-val}
      test-dev: {root: ../data/VisDrone2019-DET-test-dev}
    filters: {min_box_side: 2}
outputs:
  train:
    include: [visdrone:train]
  val-visdrone:
    include: [visdrone:val]
  test-visdrone:
    include: [visdrone:test-dev]
