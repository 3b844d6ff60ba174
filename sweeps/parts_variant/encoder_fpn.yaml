# @package _global_
# load encoder + FPN
finetune: [experiment=paper_abl_detection_camera, 'pretrained_parts=[encoder,fpn]']
