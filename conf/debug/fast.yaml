# @package _global_
# One train and one val batch, no checkpoint: checks that everything is wired.
trainer:
  fast_dev_run: true
validate_before_fit: false
