# The one-node test cluster of local_slurm.sh seen as a site of profiles/slurm: test_local_slurm.py
# writes profiles/slurm/profile.yaml with these changes into a profile of its own and runs with it.

# 1. What every site fills in, merged into the profile key by key.
profile:
  default-resources:
    slurm_partition: local              # the partition of local_slurm.sh
  slurm-status-command: squeue          # no sacct without a database; MinJobAge=3600 keeps jobs in squeue
  slurm-init-seconds-before-status-checks: 2  # the plugin polls every 40 s by default; tiny jobs take seconds
  latency-wait: 5                       # one machine, one file system: outputs are there when a job ends

# 2. The profile is sized for TUS-REC2024 nodes (up to 8 CPUs, 64 GB, a GPU); this node has 2 CPUs,
# ~23 GB and one stand-in GPU. Thread counts above `cpus` are capped at it and every memory is
# divided by `mem_divisor`, so every job fits and the jobs still ask different amounts; wall times
# and GPUs stay as the profile sets them.
node:
  cpus: 2
  mem_divisor: 4
