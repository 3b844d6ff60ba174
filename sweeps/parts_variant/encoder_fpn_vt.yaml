# @package _global_
# load encoder + FPN + view transform
finetune: [experiment=paper_abl_detection_camera, 'pretrained_parts=[encoder,fpn,view_transform]']
