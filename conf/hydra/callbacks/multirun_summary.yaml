# At the end of a multirun (`python train.py -m ...`): the collated table and plot of the jobs, printed and written
# as <hydra.sweep.dir>/summary.md and summary.png; exit status 1 when any job failed (unipad/sweeps/multirun_summary.py).
# Single runs never call it.
multirun_summary:
  _target_: unipad.sweeps.multirun_summary.MultirunSummary
  metric: null     # null: the optimized_metric the jobs report (job_status.json), e.g. val/NDS of a detection fine-tune
  stage: null      # null: the jobs' last stage (finetune with a `finetune:` list); or pretrain | finetune
  which: last      # the validation pass: first | last
  table: summary.md
  plot: summary.png
