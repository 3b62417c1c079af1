name: slurm
version: 1
description: dask-jobqueue SLURMCluster for a full trainval build (34,149 keyframes, ~300 GB of inputs).
cluster:
  queue: cpu
  cores: 8
  processes: 8            # single-threaded workers
  memory: 32GB            # per job: 4 GB per worker is ample (tasks are bounded by partition size)
  walltime: "04:00:00"
  local_directory: $TMPDIR
  job_extra_directives: ["--exclusive"]
  worker_extra_args: ["--nthreads", "1"]
scale:
  jobs: 16
