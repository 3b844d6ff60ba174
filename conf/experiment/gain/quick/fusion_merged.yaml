# @package _global_
# benchmarks/gain_v2.py (benchmarks/studies/gain_v2_quick.yaml): fusion detection fine-tuned from the merge of a
# fine-tuned camera and a fine-tuned LiDAR detector (the official fusion recipe): the preset's fusion_det recipe and
# sizes with the official fusion fine-tune's learning-rate structure (conf/experiment/gain/recipe/fusion_merged.yaml).
# The detectors merge only when their volumes have one width: the study config's kind_overrides.
defaults:
  - /experiment/gain/quick/fusion_det
  - /experiment/gain/recipe/fusion_merged
  - _self_
