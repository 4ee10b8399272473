# A tiny ViTPose on the bundled sample's COCO keypoints: trains a few steps on CPU and evaluates
# on ground-truth boxes, in well under a minute (the numbers mean nothing: random init).
#   flypose-data build recipes/sample.yaml -o build/sample
#   flypose-data train pose recipes/train/sample-pose.yaml
name: sample-pose
build: ../../build/sample
train: test-pose             # the sample has one pose set: it trains on it and scores it
eval:
  - {set: test-pose, name: COCO keypoints (sample)}
output: ../../runs/sample-pose
model: {size: tiny}
epochs: 3
batch_size: 4
lr: 0.0005
warmup_steps: 2
ema: false
downscale: [0.05, 0.20]
seed: 0
