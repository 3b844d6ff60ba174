# SLURM: each multirun job is one sbatch job (hydra-submitit-launcher), one task per GPU, which is
# what Lightning's SLURM support expects for DDP. Match the trainer to the allocation:
#   python train.py -m hydra/launcher=slurm hydra.launcher.partition=gpu \
#     hydra.launcher.gpus_per_node=4 trainer=ddp trainer.devices=4 \
#     hydra.launcher.nodes=2 trainer.num_nodes=2 hydra.launcher.timeout_min=1440 experiment=paper_pretrain_lidar
# Keys (all under hydra.launcher.):
#   partition        SLURM partition (sbatch --partition); account, qos, constraint likewise
#   gpus_per_node    GPUs per node (= trainer.devices); tasks_per_node follows it (one rank per GPU)
#   nodes            nodes per job (= trainer.num_nodes)
#   timeout_min      wall-clock limit in minutes (sbatch --time)
#   cpus_per_task    CPU cores per rank (DataLoader workers + 1); mem_gb: memory per node
#   max_num_timeout  re-queue a job this many times when it hits its time limit; each job keeps
#                    its folder (<sweep dir>/<job num>), so with resume=auto it continues from its
#                    checkpoints/last.ckpt
#   additional_parameters  any other sbatch option, e.g. {mail-type: END}
#   setup            shell lines run before srun, e.g. ["module load cuda/12.4", "source .venv/bin/activate"]
defaults:
  - submitit_slurm
partition: null
account: null
qos: null
nodes: 1
gpus_per_node: 1
tasks_per_node: ${.gpus_per_node}
cpus_per_task: 8
mem_gb: 64
timeout_min: 1440
signal_delay_s: 120
max_num_timeout: 0
array_parallelism: 16
additional_parameters: {}
setup: null
