# @package _global_
# projection layer in both stages, each stage its own (the default)
finetune: [experiment=paper_abl_detection_camera]
