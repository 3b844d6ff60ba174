# @package _global_
# the fine-tune loads and keeps the pre-training projection (shared between stages)
finetune: [experiment=paper_abl_detection_camera, task.share_projection=true]
