# Local runner: a process pool on this machine (pipeline/runner.py).
# Workers are started with the "spawn" method (fresh interpreters, see runner.MP_START_METHOD)
# and reused by every cell of a sweep. Results do not depend on workers or batch_size.
kind: local
# worker processes; null = the CPUs this process may use (os.cpu_count(), or the Slurm/cgroup
# allocation when there is one)
workers: null
address: null
# consecutive run indices simulated together by one worker (one vectorized simulate() call)
batch_size: 10
# auto: a tqdm bar when stderr is a terminal, else a log line every log_every_s seconds
progress: auto
log_every_s: 10.0
