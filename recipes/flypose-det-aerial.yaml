# FlyPose detector, stage 3 (+ Multi-Dataset): the nine aerial sources, without COCO-Person.
# Roots are relative to this file; put (or symlink) the datasets under data/ beside recipes/.
name: flypose-det-aerial
description: RT-DETRv2-S training set of the paper's '+ Multi-Dataset' stage (nine aerial datasets).
sources:
  - card: visdrone
    splits:
      train: {root: ../data/VisDrone2019-DET-train}
      test-dev: {root: ../data/VisDrone2019-DET-test-dev}
    filters: {min_box_side: 2}
  - card: seadronessee
    root: ../data/SeaDronesSee
    splits: [train, val]
  - card: heridal
    splits:
      train: {root: ../data/heridal/trainImages}
      test: {root: ../data/heridal/testImages}
  - card: vtsar
    root: ../data/VTSaR
    splits: [train, test]
  - card: dronergbt
    splits:
      Train: {root: ../data/DroneRGBT/Train}
      Test: {root: ../data/DroneRGBT/Test}
    point_box_size: 10
  - card: vtuav_det
    root: ../data/VTUAV-det
    splits: [train, val]
  - card: hit_uav
    root: ../data/HIT-UAV/normal_json
    splits: [train, test]
  - card: manipal_uav
    splits:
      train: {root: ../data/Manipal-UAV/train}
      test: {root: ../data/Manipal-UAV/test}
  - card: tinyperson
    root: ../data/tiny_set
    splits: [train, test]
    filters: {background: 0.1}
  - card: coco_person
    root: ../data/coco
    splits: [train2017, val2017]
    filters: {background: drop}
outputs:
  train:
    include: [visdrone:train, seadronessee:train, heridal:train, vtsar:train, dronergbt:Train,
              vtuav_det:train, hit_uav:train, manipal_uav:train, tinyperson:train]
  test-visdrone: {include: [visdrone:test-dev]}
  test-seadronessee: {include: [seadronessee:val]}
  test-heridal: {include: [heridal:test]}
  test-vtsar: {include: [vtsar:test]}
  test-dronergbt: {include: [dronergbt:Test]}
  test-vtuav: {include: [vtuav_det:val]}
  test-hit-uav: {include: [hit_uav:test]}
  test-manipal: {include: [manipal_uav:test]}
  test-tinyperson: {include: [tinyperson:test]}
  test-coco-person: {include: [coco_person:val2017]}
