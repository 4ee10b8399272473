# The FlyPose paper's detection table (Table 2): AP and AR per test set and the average over the
# aerial test sets weighted by their image counts. COCO-Person val is shown (it watches the
# frontal-view skill) but is not averaged, as in the paper.
#
#   flypose-data build recipes/flypose-det.yaml -o build/flypose-det        # the test sets
#   (run the detector on each test set: COCO results under runs/detector/)
#   flypose-data eval-table recipes/flypose-table2.yaml                    # --format csv|json, --digits N
#
# On the training machine, 'flypose-data eval GT RESULTS --json runs/detector/eval-SET.json' saves
# each evaluation; replace a set's gt/results by 'from: ../runs/detector/eval-SET.json' to build the
# table from those files alone. FlyPose-104's ground truth is a release's annotations.json.
name: FlyPose detector (Table 2)
type: bbox
max_dets: [1, 10, 100]     # AR is AR@100, as the paper reports
weights: images            # frames, as the paper counts them
sets:
  - {name: COCO-Person val, gt: ../build/flypose-det/test-coco-person.json, results: ../runs/detector/test-coco-person.json, average: false}
  - {name: VisDrone-Person test-dev, gt: ../build/flypose-det/test-visdrone.json, results: ../runs/detector/test-visdrone.json}
  - {name: Manipal-UAV test, gt: ../build/flypose-det/test-manipal.json, results: ../runs/detector/test-manipal.json}
  - {name: HIT-UAV-Person test (infrared), gt: ../build/flypose-det/test-hit-uav.json, results: ../runs/detector/test-hit-uav.json}
  - {name: FlyPose-104, gt: ../dist/FlyPose-104-v1.0.0/annotations.json, results: ../runs/detector/flypose104.json}
