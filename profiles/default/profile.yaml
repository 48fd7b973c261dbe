# Loaded automatically by every `snakemake` call in this directory: local defaults only.
# Site settings (SLURM partition, account) live in profiles/slurm, never here.
printshellcmds: true
rerun-incomplete: true
