# One-cycle cosine schedule with cyclic momentum (official LiDAR recipe: 2e-5 -> 2e-4 -> 2e-9).
_target_: unipad.tasks.schedules.one_cycle
_partial_: true
max_lr: 2.0e-4
pct_start: 0.4
div_factor: 10.0
final_div_factor: 1.0e4
