# @package _global_
# the baseline: the same fine-tune from random initialisation (the job's pre-training stage still runs)
finetune: [experiment=paper_abl_detection_camera, pretrained=null]
