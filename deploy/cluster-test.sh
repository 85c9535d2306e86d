#!/usr/bin/env bash
# `make cluster-test`: runs deploy/slurm/submit.sh on a one-node Slurm
# cluster started here on loopback (munged, slurmctld, slurmd with a scratch
# config), then checks the merged cache's sha256 against a one-machine bake
# and every frame's sha256 against a one-machine render. Installs slurm-wlm
# and munge if missing (Debian, as root). Stops everything it started, also
# on failure. About a minute on 2 cores.
#
#   deploy/cluster-test.sh [--bin DIR] [--shards N] [--keep]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
bin=$root/target/release
shards=3
keep=0
while [ $# -gt 0 ]; do
  case "$1" in
    --bin) bin=$2; shift 2 ;;
    --shards) shards=$2; shift 2 ;;
    --keep) keep=1; shift ;;
    *) echo "cluster-test: unknown argument $1" >&2; exit 2 ;;
  esac
done
scene=$root/scenes/cornell-box/cornell.obj
path=$root/scenes/cornell-box/path.json
bake_flags="--light-paths 256 --cells 2048"
render_flags="--width 64 --height 64"
say() { echo "cluster-test: $*"; }

[ -x "$bin/bake" ] && [ -x "$bin/render" ] || (cd "$root" && cargo build --release --locked)
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  say "installing slurm-wlm and munge"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
fi

scratch=$(mktemp -d /tmp/lls-cluster.XXXXXX)
chmod 755 "$scratch"
started_munge=0
cleanup() {
  local rc=$?
  for pidfile in "$scratch/slurmd.pid" "$scratch/slurmctld.pid"; do
    if [ -s "$pidfile" ]; then kill "$(cat "$pidfile")" 2>/dev/null || true; fi
  done
  if [ "$started_munge" = 1 ] && [ -s "$scratch/munge-run/munged.pid" ]; then
    kill "$(cat "$scratch/munge-run/munged.pid")" 2>/dev/null || true
  fi
  sleep 1
  if [ "$rc" != 0 ]; then
    say "FAILED (exit $rc); logs:"
    tail -n 20 "$scratch"/*.log "$scratch"/work/logs/*.out 2>/dev/null || true
  fi
  if [ "$keep" = 1 ]; then say "kept $scratch"; else rm -rf "$scratch"; fi
  exit "$rc"
}
trap cleanup EXIT INT TERM

# munge: our own key, socket and daemon (as the munge user) in the scratch
# folder, so that nothing of the machine's is touched.
# (The key's folder private to munge; the socket's open to all, as munged
# requires.)
mkdir -p "$scratch/munge" "$scratch/munge-run"
head -c 1024 /dev/urandom > "$scratch/munge/munge.key"
chown -R munge:munge "$scratch/munge" "$scratch/munge-run"
chmod 700 "$scratch/munge"
chmod 755 "$scratch/munge-run"
chmod 400 "$scratch/munge/munge.key"
socket=$scratch/munge-run/munge.socket
runuser -u munge -- munged --key-file="$scratch/munge/munge.key" --socket="$socket" \
  --pid-file="$scratch/munge-run/munged.pid" --log-file="$scratch/munge/munged.log" \
  --seed-file="$scratch/munge/munged.seed"
started_munge=1

# Slurm: a scratch config on loopback, on ports nobody else uses.
host=$(hostname -s)
cpus=$(nproc)
mem=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 * 9 / 10 ))
port=$(( 20000 + ($$ % 10000) * 2 ))
mkdir -p "$scratch/state" "$scratch/spool"
export SLURM_CONF=$scratch/slurm.conf
cat > "$SLURM_CONF" <<EOF
ClusterName=llstest
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$port
SlurmdPort=$((port + 1))
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$socket
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
MpiDefault=none
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MailProg=/bin/true
StateSaveLocation=$scratch/state
SlurmdSpoolDir=$scratch/spool
SlurmctldPidFile=$scratch/slurmctld.pid
SlurmdPidFile=$scratch/slurmd.pid
SlurmctldLogFile=$scratch/slurmctld.log
SlurmdLogFile=$scratch/slurmd.log
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=lls Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF"
for _ in $(seq 60); do
  if sinfo -h -o '%T' 2>/dev/null | grep -q idle; then break; fi
  sleep 1
done
sinfo -h -o '%T' | grep -q idle || { say "the node did not come up"; exit 1; }
say "one-node cluster up ($host, $cpus CPUs, ports $port-$((port + 1)))"

work=$scratch/work
ids=$("$root/deploy/slurm/submit.sh" --bin "$bin" --scene "$scene" --path "$path" --work "$work" \
  --shards "$shards" --frames-per-task 3 --bake-flags "$bake_flags" --render-flags "$render_flags")
say "submitted: $ids"
set -- $ids
jobs="$2,$4,$6"
t0=$(date +%s)
while squeue -h -j "$jobs" 2>/dev/null | grep -q .; do
  if [ $(( $(date +%s) - t0 )) -gt 170 ]; then
    squeue -j "$jobs"
    say "jobs still running after 170 s"
    exit 1
  fi
  sleep 2
done
for j in $2 $4 $6; do
  state=$(scontrol -o show job "$j" 2>/dev/null | grep -o 'JobState=[A-Z_]*' | sort -u | tr '\n' ' ')
  say "job $j: ${state:-gone}"
  case "$state" in *COMPLETED*) ;; *) say "job $j did not complete"; exit 1 ;; esac
  case "$state" in *FAILED*|*CANCELLED*|*TIMEOUT*) say "a task of job $j failed"; exit 1 ;; esac
done

"$root/deploy/compare-with-one-machine.sh" "$work" "$bin" "$scene" "$path" "$bake_flags" "$render_flags"
say "OK: $shards shards merged on Slurm ($(( $(date +%s) - t0 )) s on the cluster)"
