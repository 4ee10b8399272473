# FlyPose pose model: UAV-Human (finetuning) plus COCO keypoints, and their test sets.
name: flypose-pose
description: ViTPose-S training set (UAV-Human pose + COCO person keypoints).
sources:
  - card: uav_human
    root: ../data/UAV-Human/pose
    splits: [train, test]
  - card: coco_keypoints
    root: ../data/coco
    splits: [train2017, val2017]
outputs:
  train:
    include: [uav_human:train, coco_keypoints:train2017]
  train-uav-human:           # the paper's finetuning set: UAV-Human v1 train alone
    include: [uav_human:train]
  test-uav-human: {include: [uav_human:test]}
  val-coco: {include: [coco_keypoints:val2017]}
