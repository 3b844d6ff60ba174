# @package _global_
# projection in pre-training only; the fine-tune reads the encoder volume directly
finetune: [experiment=paper_abl_detection_camera, neck=identity]
