#!/usr/bin/env bash
# A one-node SLURM cluster on this machine, for testing the cluster path (tests/cluster/):
# munged, slurmctld and slurmd on localhost, run as root without systemd, all state (config, keys,
# spool, logs, pid files) under one directory. The one thing outside it is a link
# /etc/slurm/slurm.conf -> that directory's slurm.conf, made only where no config is there (see up).
#
#   tests/cluster/local_slurm.sh up       # start (no-op when it already runs); prints SLURM_CONF
#   tests/cluster/local_slurm.sh status   # exit 0 when the node takes jobs
#   tests/cluster/local_slurm.sh down     # stop the daemons, remove the state directory
#
# Clients (sbatch, squeue, scontrol, the Snakemake SLURM plugin) find the cluster through
# SLURM_CONF=$ULTRASODM_SLURM_DIR/slurm.conf or the link; the default directory is /tmp/ultrasodm-slurm.
set -euo pipefail

STATE="${ULTRASODM_SLURM_DIR:-/tmp/ultrasodm-slurm}"
CONF="$STATE/slurm.conf"
SITE_CONF=/etc/slurm/slurm.conf # where Debian's SLURM commands look when SLURM_CONF is not set
export SLURM_CONF="$CONF"

die() {
  echo "local_slurm.sh: $*" >&2
  exit 1
}

# A daemon runs when its pid file names a live process.
running() { [ -f "$STATE/$1.pid" ] && kill -0 "$(cat "$STATE/$1.pid")" 2>/dev/null; }

# The node takes jobs: slurmctld answers and reports the node idle/mixed/allocated (not down).
node_ready() {
  local state
  state="$(sinfo -h -N -o '%T' 2>/dev/null | head -n1)" || return 1
  case "$state" in idle* | mixed* | alloc*) return 0 ;; *) return 1 ;; esac
}

write_config() {
  local host mem
  host="$(hostname -s)"
  # The node's real memory as slurmd itself measures it: a larger RealMemory would drain the node.
  mem="$(slurmd -C | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p')"
  [ -n "$mem" ] || die "slurmd -C did not report the node's memory"
  mkdir -p "$STATE"/{ctld,spool,log}
  # A key of its own (the munge package's /etc/munge key belongs to the munge user, not to us).
  [ -f "$STATE/munge.key" ] || (umask 077 && dd if=/dev/urandom of="$STATE/munge.key" bs=1 count=1024 status=none)
  # slurmd drops a GPU without a device file; /dev/null stands in for one
  echo "NodeName=$host Name=gpu Count=1 File=/dev/null" >"$STATE/gres.conf"
  cat >"$CONF" <<EOF
ClusterName=ultrasodm-local
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$STATE/munge.socket
StateSaveLocation=$STATE/ctld
SlurmdSpoolDir=$STATE/spool
SlurmctldPidFile=$STATE/slurmctld.pid
SlurmdPidFile=$STATE/slurmd.pid
SlurmctldLogFile=$STATE/log/slurmctld.log
SlurmdLogFile=$STATE/log/slurmd.log
# no systemd, no cgroups: processes tracked by their parent, tasks not bound
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
# cores and memory are consumable: a job asking more than the node has is refused, as on a cluster
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/builtin
ReturnToService=2
# finished jobs stay known to slurmctld for an hour: squeue reports their end state to Snakemake
# and the test reads their resources back with scontrol show job
MinJobAge=3600
KillWait=5
# one stand-in GPU (gres.conf): the node has none, but a job's --gpus request is scheduled
# and recorded as on a GPU cluster (the jobs themselves run on the CPU: device auto)
GresTypes=gpu
NodeName=$host NodeAddr=127.0.0.1 CPUs=2 RealMemory=$mem Gres=gpu:1 State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
}

up() {
  command -v sbatch >/dev/null && command -v slurmctld >/dev/null && command -v slurmd >/dev/null \
    && command -v munged >/dev/null || die "slurm-wlm and munge are not installed (apt-get install slurm-wlm munge)"
  [ "$(id -u)" = 0 ] || die "must run as root (slurmd starts jobs as any user)"
  if running munged && running slurmctld && running slurmd && node_ready; then
    echo "SLURM_CONF=$CONF"
    return 0
  fi
  down quiet # a half-started cluster: start again from nothing
  # Inside a job the Snakemake jobstep plugin runs the rule with `srun` after dropping every SLURM_*
  # variable, SLURM_CONF too: that srun reads the default path, so the config must be found there.
  if [ -e "$SITE_CONF" ] && [ "$(readlink "$SITE_CONF")" != "$CONF" ]; then
    die "$SITE_CONF exists and is not ours: not starting a second cluster beside a real one"
  fi
  write_config
  mkdir -p "$(dirname "$SITE_CONF")"
  ln -sfn "$CONF" "$SITE_CONF"
  munged --force --key-file="$STATE/munge.key" --socket="$STATE/munge.socket" --pid-file="$STATE/munged.pid" \
    --log-file="$STATE/log/munged.log" --seed-file="$STATE/munged.seed"
  slurmctld -f "$CONF"
  slurmd -f "$CONF"
  # slurmd registers within a few seconds; the first registration may leave the node "unknown"
  for _ in $(seq 60); do
    node_ready && {
      echo "SLURM_CONF=$CONF"
      return 0
    }
    sleep 1
  done
  tail -n 20 "$STATE"/log/*.log >&2 || true
  die "the node did not come up within 60 s (logs above)"
}

down() {
  local name pid
  for name in slurmd slurmctld munged; do
    if running "$name"; then
      pid="$(cat "$STATE/$name.pid")"
      kill "$pid"
      # wait for it to exit (slurmd first, so no job step outlives its daemon)
      for _ in $(seq 30); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
      kill -0 "$pid" 2>/dev/null && kill -9 "$pid"
    fi
  done
  [ "$(readlink "$SITE_CONF" 2>/dev/null)" = "$CONF" ] && rm -f "$SITE_CONF"
  rm -rf "$STATE"
  [ "${1:-}" = quiet ] || echo "local SLURM cluster stopped, $STATE removed"
}

status() {
  if running munged && running slurmctld && running slurmd && node_ready; then
    echo "running: SLURM_CONF=$CONF"
    sinfo
  else
    echo "not running"
    return 1
  fi
}

case "${1:-}" in
  up) up ;;
  down) down ;;
  status) status ;;
  *) die "usage: $0 up|down|status" ;;
esac
