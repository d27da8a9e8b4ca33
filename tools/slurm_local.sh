#!/usr/bin/env bash
# A single-node SLURM cluster on this machine, for tests and for trying `nvsmask3d benchmark --launcher slurm`.
#
#   tools/slurm_local.sh start DIR   # writes DIR/slurm.conf, starts munged, slurmctld and slurmd; waits for the node
#   export SLURM_CONF=DIR/slurm.conf # then sbatch, squeue, scancel, sinfo talk to it
#   tools/slurm_local.sh stop DIR    # stops the three daemons (DIR keeps the logs)
#
# Needs Debian's slurm-wlm and munge (apt-get install -y slurm-wlm munge) and root (slurmd runs jobs as their
# submitting user). Everything the daemons write (state, spool, logs, pid files, the munge key and socket) is under
# DIR. There is no accounting database: squeue (which keeps ended jobs for MinJobAge seconds) tells job states.
set -euo pipefail

usage() { echo "usage: $0 start|stop|status DIR" >&2; exit 2; }
[[ $# -eq 2 ]] || usage
cmd=$1
dir=$(mkdir -p "$2" && cd "$2" && pwd)
conf=$dir/slurm.conf

stop_pid() {  # stop_pid FILE NAME: TERM the daemon whose pid FILE holds, wait for it, KILL if it lingers
  local file=$1 name=$2 pid
  [[ -f $file ]] || return 0
  pid=$(cat "$file")
  if kill -0 "$pid" 2>/dev/null; then
    kill "$pid" 2>/dev/null || true
    for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -9 "$pid" 2>/dev/null || true
    echo "stopped $name ($pid)"
  fi
  rm -f "$file"
}

case $cmd in
start)
  for bin in munged slurmctld slurmd sinfo; do
    command -v "$bin" >/dev/null || { echo "$bin not found: apt-get install -y slurm-wlm munge" >&2; exit 1; }
  done
  mkdir -p "$dir"/{state,spool,log,run}
  host=$(hostname -s)
  cpus=$(nproc)
  mem_mb=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 * 9 / 10 ))
  [[ -f $dir/munge.key ]] || { dd if=/dev/urandom of="$dir/munge.key" bs=1024 count=1 status=none; chmod 400 "$dir/munge.key"; }
  cat > "$conf" <<EOF
# Written by tools/slurm_local.sh: a one-node cluster on $host.
ClusterName=nvsmask3d-local
SlurmctldHost=$host
SlurmUser=$(id -un)
AuthType=auth/munge
AuthInfo=socket=$dir/run/munge.socket
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
ReturnToService=2
MinJobAge=3600
KillWait=5
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/run/slurmctld.pid
SlurmdPidFile=$dir/run/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
SlurmctldPort=$(( 16817 + RANDOM % 2000 ))
SlurmdPort=$(( 18817 + RANDOM % 2000 ))
DefMemPerCPU=$(( mem_mb / cpus ))
NodeName=$host CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
  munged --force --key-file="$dir/munge.key" --socket="$dir/run/munge.socket" --pid-file="$dir/run/munged.pid" \
    --log-file="$dir/log/munged.log" --seed-file="$dir/run/munge.seed"
  slurmctld -f "$conf" -i
  slurmd -f "$conf"
  export SLURM_CONF=$conf
  for _ in $(seq 120); do
    state=$(sinfo -h -N -n "$host" -o %t 2>/dev/null || true)
    if [[ $state == idle ]]; then
      echo "SLURM up: node $host idle ($cpus CPUs, ${mem_mb} MB). export SLURM_CONF=$conf"
      exit 0
    fi
    sleep 0.5
  done
  echo "the node did not become idle (state: ${state:-none}); see $dir/log/" >&2
  exit 1
  ;;
stop)
  stop_pid "$dir/run/slurmd.pid" slurmd
  stop_pid "$dir/run/slurmctld.pid" slurmctld
  stop_pid "$dir/run/munged.pid" munged
  ;;
status)
  SLURM_CONF=$conf sinfo -N
  ;;
*)
  usage
  ;;
esac
