# Local runner: a process pool on this machine (pipeline/runner.py), the schema's defaults
# (pipeline/schema.py RunnerParams). Workers are started with "spawn" and reused by every
# cell of a sweep; results do not depend on workers or batch_size.
kind: local
