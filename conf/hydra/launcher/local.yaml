# Sequential local multirun: one job after the other in this process (Hydra's basic launcher).
#   python train.py -m hydra/launcher=local mask.ratio=0.5,0.8
# A failing job ends only itself (<job>/job_status.json, unipad/sweeps/sweep_job.py); the comparison table is printed
# at the end and the multirun exits 1 if any job failed (conf/hydra/callbacks/multirun_summary.yaml).
defaults:
  - basic
