# Linear warm-up (500 steps from lr/3) then cosine to 1e-3 lr (official camera recipe).
_target_: unipad.tasks.schedules.warmup_cosine
_partial_: true
warmup_steps: 500
warmup_ratio: 0.3333333
min_lr_ratio: 1.0e-3
