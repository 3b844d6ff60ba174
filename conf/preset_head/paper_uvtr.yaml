# @package _global_
# preset=paper: the head group's values are the paper's sizes.
