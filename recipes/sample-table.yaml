# The paper's table layout on the bundled sample, over stand-in results (README, "Evaluating"):
#   flypose-data build recipes/sample.yaml -o build/sample
#   python scripts/make_example_results.py build/sample/test-visdrone.json -o results.json
#   python scripts/make_example_results.py build/sample/test-aerial.json -o aerial-results.json
#   flypose-data eval-table recipes/sample-table.yaml
# Paths are relative to this file: the checkout's build/sample and the results in the checkout.
name: sample detector table (stand-in results)
type: bbox
max_dets: [1, 10, 100]
weights: images
sets:
  - {name: VisDrone (sample), gt: ../build/sample/test-visdrone.json, results: ../results.json}
  - {name: aerial (sample), gt: ../build/sample/test-aerial.json, results: ../aerial-results.json}
