# The ablation of the paper's pose model: the same recipe without the downscale augmentation.
# (ViTPose-S 256x192 finetuned on UAV-Human v1 train from COCO weights.)
#   flypose-data build recipes/flypose-pose.yaml -o build/flypose-pose
#   flypose-data train pose recipes/train/vitpose-s-uav-human-no-downscale.yaml
# Several GPUs: accelerate launch --multi_gpu --num_processes N -m flypose_data.cli train pose <this file>
# The COCO-pretrained ViTPose-S is not shipped and nothing is downloaded: put a transformers
# save_pretrained folder of it at models/vitpose-s-coco (a checkpoint converted from the official
# one, or a folder written by 'flypose-data train pose' on COCO).
name: vitpose-s-uav-human-no-downscale
build: ../../build/flypose-pose
train: train-uav-human
eval:
  - {set: test-uav-human, name: UAV-Human v1 test}
  # the paper scores on the trained detector's boxes too: add
  # detections: ../../runs/detector-on-uav-human-test.json   (COCO box results on that set)
output: ../../runs/vitpose-s-uav-human-no-downscale
model: {checkpoint: ../../models/vitpose-s-coco}
# the official ViTPose 256x192 recipe (shared/notes/training.md): AdamW 5e-4, wd 0.1, grad clip 1.0,
# 210 epochs with steps at 170 and 200, 500-step warm-up; layer-wise decay 0.9 (ViTPose's repository;
# mmpose 1.x uses 0.8); batch 64 per GPU x 8
epochs: 210                 # the paper finetunes 170-210 epochs
lr: 0.0005
weight_decay: 0.1
clip_grad_norm: 1.0
warmup_steps: 500
lr_milestones: [170, 200]
lr_gamma: 0.1
layer_decay: 0.9
batch_size: 64
ema: false
padding: 1.25
sigma: 2.0
augment: standard           # flip, half-body (0.3), scale 0.5-1.5, rotation 40, centre shift
downscale: null             # the ablation: no downscale
downscale_mode: resolution  # how the shrink is applied: see flypose_data.augment.AerialDownscale
downscale_p: 0.5            # not stated in the paper: this config's choice
flip_test: true
keypoint_threshold: 0.2
nms_oks: 0.9
num_workers: 8
seed: 0
