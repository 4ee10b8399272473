# A tiny RT-DETRv2 on the bundled sample: trains a few steps on CPU and evaluates, in about a
# minute. The way to try training (the numbers mean nothing: 0.4 M random-init parameters).
#   flypose-data build recipes/sample.yaml -o build/sample
#   flypose-data train detector recipes/train/sample-detector.yaml
name: sample-detector
build: ../../build/sample
train: train
eval:
  - {set: test-visdrone, name: VisDrone (sample)}
  - {set: test-aerial, name: aerial (sample)}
output: ../../runs/sample-detector
model: {size: tiny}
input_size: 320
epochs: 2
batch_size: 2
lr: 0.0005
warmup_steps: 4
ema: {decay: 0.99, warmup_steps: 4}
loss: nwd
nwd_constant: 3.2            # C scales with the input: 12.8 px at 1280, so 3.2 px at 320
seed: 0
