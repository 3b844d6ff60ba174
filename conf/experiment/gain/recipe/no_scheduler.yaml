# @package _global_
# conf/experiment/gain/recipe/fusion_merged.yaml's first step: no scheduler node, so the one it sets next starts empty
# (a preset's scheduler keys, e.g. preset=cpu fusion's warmup_steps, would reach a schedule that takes none).
scheduler: null
