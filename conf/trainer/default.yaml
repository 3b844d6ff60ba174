_target_: lightning.Trainer
accelerator: auto
devices: 1
max_epochs: 12
max_steps: -1                  # -1 = no step budget (max_epochs decides)
gradient_clip_val: 35.0
log_every_n_steps: 10
check_val_every_n_epoch: 1
val_check_interval: null       # with check_val_every_n_epoch: null, validate every N training steps (step budgets)
num_sanity_val_steps: 0
enable_progress_bar: auto    # auto: only when stdout is a terminal (redirected, a bar is \r noise; train.log has a metrics line per validation)
enable_model_summary: false   # callbacks.model_size logs one line instead (Lightning's table prints "Total FLOPs: 0")
accumulate_grad_batches: 1     # effective batch = data.batch_size x devices x num_nodes x this (callbacks.effective_batch logs it)
deterministic: false
precision: 32-true
default_root_dir: ${paths.run_dir}
# Checkpoints are written atomically (temp file + fsync + rename) and never with NaN/Inf weights.
plugins:
  - _target_: unipad.callbacks.checkpointing.AtomicCheckpointIO
