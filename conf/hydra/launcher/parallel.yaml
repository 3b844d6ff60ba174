# Parallel local multirun: jobs in separate worker processes (hydra-joblib-launcher, loky backend).
#   python train.py -m hydra/launcher=parallel hydra.launcher.n_jobs=2 threads=1 mask.ratio=0.5,0.8
# A failing job ends only itself (<job>/job_status.json, unipad/sweeps/sweep_job.py); the comparison table is printed
# at the end and the multirun exits 1 if any job failed (conf/hydra/callbacks/multirun_summary.yaml).
# Keys: n_jobs = jobs at once (-1 = one per CPU). Give each job cores / n_jobs torch threads
# (threads=...) and keep data.num_workers small, or the jobs fight over the cores.
defaults:
  - joblib
n_jobs: 2
prefer: processes
verbose: 0
