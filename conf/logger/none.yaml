# @package _global_
# No loggers (metrics.json, summary.json and the progress bar remain); the LR monitor needs a logger.
logger: {}
callbacks:
  lr_monitor: null
