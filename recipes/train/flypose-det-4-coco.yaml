# The FlyPose paper's detector stages (Table 2 rows) as configs over the paper's recipes. Build the
# sets first (flypose-data build recipes/flypose-det.yaml -o build/flypose-det, and the recipe named
# below), release FlyPose-104 into dist/, then run the stages in order: each starts from the best
# checkpoint of the one before.  One GPU:   flypose-data train detector recipes/train/<stage>.yaml
# Several:  accelerate launch --multi_gpu --num_processes N -m flypose_data.cli train detector <stage>.yaml
#
# Stage 4, + COCO-Person: the nine aerial sources and COCO-Person train (recipes/flypose-det.yaml).
name: flypose-det-4-coco
build: ../../build/flypose-det
train: train
model: {checkpoint: ../../runs/flypose-det-3-multi/checkpoints/best}
output: ../../runs/flypose-det-4-coco
epochs: 60                  # not stated in the paper for this stage: this config's choice
loss: giou                  # the paper: GIoU for stages 1-4, NWD for stage 5
eval:
  - {set: test-coco-person, build: ../../build/flypose-det, name: COCO-Person val, average: false}
  - {set: test-visdrone, build: ../../build/flypose-det, name: VisDrone-Person test-dev}
  - {set: test-manipal, build: ../../build/flypose-det, name: Manipal-UAV test}
  - {set: test-hit-uav, build: ../../build/flypose-det, name: HIT-UAV-Person test (infrared)}
  - {file: ../../dist/FlyPose-104-v1.0.0/annotations.json, images: ../../dist/FlyPose-104-v1.0.0/images, name: FlyPose-104}
input_size: 1280            # the paper trains and exports at 1280x1280, plain resize (official: 640)
resize: plain               # the paper's exported model
augment: aerial_detection   # this config's choice (official: photometric distort, zoom-out, IoU crop, flip, multi-scale 480-800, stopped for the last 3 of 120 epochs; not reproduced)
dont_care: fill_mean        # this config's choice (the official loader turns crowd regions into background)
lr: 0.0001                  # official RT-DETRv2-S (rtdetrv2_r18vd_120e_coco.yml): AdamW 1e-4
backbone_lr_factor: 1.0     # official: the S config's own optimizer list replaces the r50 include's backbone 1e-5, so its backbone trains at 1e-4
weight_decay: 0.0001        # official: 1e-4
no_decay: norm              # official: weight decay 0 only for parameters named norm or bn (biases are decayed)
clip_grad_norm: 0.1         # official: clip_max_norm 0.1
warmup_steps: 2000          # official: LinearWarmup 2000
ema: {decay: 0.9999, warmup_steps: 2000}  # official: ModelEMA 0.9999, 2000 warm-up
batch_size: 8               # not stated in the paper: this config's choice (official: 16 in total)
max_dets: [1, 10, 100]      # AR@100, as the paper reports
num_workers: 8              # this config's choice
seed: 0                     # this config's choice
