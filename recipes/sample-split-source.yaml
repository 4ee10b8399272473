# One source split between sets by its files: Manipal-UAV's public release ships one split
# (test); here its frames flown at a numbered altitude train and its low-light frames test.
#   flypose-data build recipes/sample-split-source.yaml -o build/split-source
# The split key stays the split the files are (`test`: each image keeps split "test" in its
# attributes); the two source names keep the two parts apart, and the build refuses any file
# that both a training and a held-out set use (paths resolved, links included).
name: sample-split-source
sources:
  - card: manipal_uav
    name: manipal_fit                       # the part that trains
    splits:
      test: {root: "@sample/manipal_uav/test", annotations: "labels/[0-9]*.txt"}
  - card: manipal_uav                       # the part that tests (named manipal_uav)
    splits:
      test: {root: "@sample/manipal_uav/test", annotations: "labels/lowlight_*.txt"}
outputs:
  train: {include: ["manipal_fit:test"]}
  test-manipal: {include: ["manipal_uav:test"]}
