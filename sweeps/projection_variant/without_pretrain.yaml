# @package _global_
# no projection in pre-training; the fine-tune has its own
defaults:
  - override /neck: identity
finetune: [experiment=paper_abl_detection_camera, neck=projection]
