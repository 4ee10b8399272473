"""The top-down pipeline on images, folders, COCO sets, videos and streams (`flypose-data predict`).

Import `flypose_data.predict.pipeline` (frames in, COCO results out) and `.models` (checkpoint or
ONNX backends); ONNX prediction needs onnxruntime only, not torch.
"""
