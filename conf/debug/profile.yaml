# @package _global_
# Few steps with Lightning's simple profiler (per-hook timings printed at the end).
trainer:
  max_steps: 20
  profiler: simple
