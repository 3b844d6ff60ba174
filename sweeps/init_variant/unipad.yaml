# @package _global_
# fine-tune from the UniPAD pre-training of this job
finetune: [experiment=paper_abl_detection_camera]
