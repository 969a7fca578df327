# Send the cells of a sweep to Slurm, one job-array task per cell, with Hydra's submitit
# launcher (the `slurm` extra, installed by `make venv`: pip install -e ".[slurm]").
#   aoa-run -m hydra/launcher=slurm hydra.launcher.partition=cpu experiment=table2_3
# Inside each job the cell runs with runner=local on the job's cpus_per_task (runner.workers:
# null uses the CPUs Slurm allocated). out= must be on a file system the nodes share.
# See docs/RUNNING.md ("Slurm").
defaults:
  - submitit_slurm   # the plugin's SlurmQueueConf (hydra/launcher/submitit_slurm)
  - _self_

submitit_folder: ${hydra.sweep.dir}/.submitit/%j
name: aoa-ipp
timeout_min: 720        # one cell: 100 runs of a 500 s scenario take minutes with LSLA l<=3
nodes: 1
tasks_per_node: 1
cpus_per_task: 8        # = worker processes of the cell's local pool
mem_gb: 8
gpus_per_node: null
partition: null         # set for your cluster, e.g. hydra.launcher.partition=cpu
qos: null
array_parallelism: 32   # cells running at the same time
# a job that resumes is safe: a resubmitted cell keeps its completed runs
max_num_timeout: 2
setup:
  - export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
additional_parameters: {}   # other sbatch options, e.g. {account: myproject}
