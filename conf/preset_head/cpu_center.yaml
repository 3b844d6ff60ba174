# @package _global_
# preset=cpu: the head group's values.
