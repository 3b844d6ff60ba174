# @package _global_
# load the pre-trained image encoder only
finetune: [experiment=paper_abl_detection_camera, 'pretrained_parts=[encoder]']
