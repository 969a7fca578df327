# Dask runner: batches go to an existing Dask cluster through
# distributed.Client(address).get_executor(), a concurrent.futures.Executor.
#   aoa-run runner=dask runner.address=tcp://HOST:8786 ...
# The workers must import this project (same environment) and see the out= directory
# (shared file system): each worker writes its runs' MCAP files itself. runner.address is
# required: without it aoa-run stops with "runner.address: required ..." (exit 2).
kind: dask
