#!/bin/bash
# Checks the Slurm path for real on this machine: installs Slurm and MUNGE from the Debian
# packages if needed, starts a one-node cluster (slurmctld + slurmd as root, no systemd, a
# private slurm.conf for this host with 2 CPUs), submits scripts/slurm/selftest.ron as a
# 2-shard array plus the dependent merge (scripts/slurm/submit.sh), waits, and compares the
# merged outputs byte for byte with an unsharded run of the same pipeline.
#
#   scripts/slurm/selftest.sh            (as root, from the repository root)
#
# Environment: GRAPH_RUN (default target/release/graph-run, built if missing), SELFTEST_DIR
# (default /tmp/slurm-selftest), SHARDS (default 2). The daemons it started are stopped at the
# end. Exit status 0 when the merged outputs equal the unsharded ones.
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT=$PWD
W=${SELFTEST_DIR:-/tmp/slurm-selftest}
SHARDS=${SHARDS:-2}
GRAPH_RUN=${GRAPH_RUN:-$ROOT/target/release/graph-run}
PIPELINE=$ROOT/scripts/slurm/selftest.ron
[ "$(id -u)" = 0 ] || { echo "selftest.sh: run as root (it starts slurmd and munged)" >&2; exit 2; }

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    echo "== installing slurm-wlm and munge"
    DEBIAN_FRONTEND=noninteractive apt-get install -y slurm-wlm munge
fi
if [ ! -x "$GRAPH_RUN" ]; then
    echo "== building graph-run"
    cargo build --release -p mocap-graph --bin graph-run
fi

rm -rf "$W"
mkdir -p "$W"/{state,spool,log}
HOST=$(hostname -s)
export SLURM_CONF=$W/slurm.conf
cat >"$SLURM_CONF" <<CONF
ClusterName=selftest
SlurmctldHost=$HOST
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$W/state
SlurmdSpoolDir=$W/spool
SlurmctldPidFile=$W/slurmctld.pid
SlurmdPidFile=$W/slurmd.pid
SlurmctldLogFile=$W/log/slurmctld.log
SlurmdLogFile=$W/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
MpiDefault=none
MinJobAge=600
NodeName=$HOST CPUs=2 State=UNKNOWN
PartitionName=selftest Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
CONF

PIDS=()
cleanup() {
    # Newest first (slurmd, slurmctld, munged), each waited for.
    for ((i = ${#PIDS[@]} - 1; i >= 0; i--)); do
        kill "${PIDS[i]}" 2>/dev/null || true
        wait "${PIDS[i]}" 2>/dev/null || true
    done
}
trap cleanup EXIT

echo "== munge"
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    [ -s /etc/munge/munge.key ] || { mungekey --create --keyfile=/etc/munge/munge.key 2>/dev/null || create-munge-key -f; }
    chown munge:munge /etc/munge/munge.key && chmod 400 /etc/munge/munge.key
    mkdir -p /run/munge /var/log/munge /var/lib/munge && chown munge:munge /run/munge /var/log/munge /var/lib/munge
    # setpriv execs munged itself (as the munge user), so $! is the daemon and cleanup stops it.
    setpriv --reuid=munge --regid=munge --init-groups munged --foreground >"$W/log/munged.log" 2>&1 &
    PIDS+=($!)
    for _ in $(seq 50); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.2; done
    munge -n | unmunge >/dev/null
fi

echo "== slurmctld and slurmd on $HOST"
slurmctld -D -i >"$W/log/slurmctld.out" 2>&1 &
PIDS+=($!)
sleep 2
slurmd -D >"$W/log/slurmd.out" 2>&1 &
PIDS+=($!)
for _ in $(seq 60); do
    state=$(sinfo -h -N -o %t 2>/dev/null | head -1 || true)
    [ "$state" = idle ] && break
    sleep 1
done
sinfo
[ "$state" = idle ] || { echo "the node did not come up ($state); see $W/log" >&2; exit 1; }

echo "== unsharded reference run"
"$GRAPH_RUN" "$PIPELINE" --out "$W/unsharded" --quiet >"$W/unsharded.txt" 2>&1

echo "== sbatch: $SHARDS-shard array + merge"
start=$(date +%s)
GRAPH_RUN=$GRAPH_RUN scripts/slurm/submit.sh "$PIPELINE" "$W/sharded" "$SHARDS" | tee "$W/submit.txt"
merge=$(sed -n 's/^merge job: //p' "$W/submit.txt")
array=$(sed -n 's/^shard array: \([0-9]*\).*/\1/p' "$W/submit.txt")
while squeue -h -j "$merge,$array" 2>/dev/null | grep -q .; do sleep 2; done
echo "queue drained after $(($(date +%s) - start)) s"
for j in "$array" "$merge"; do scontrol show job "$j" | grep -E "JobId=|JobState=" | paste - - ; done
scontrol show job "$merge" | grep -q "JobState=COMPLETED" || { echo "merge job did not complete" >&2; cat "$W"/sharded/slurm-*.out >&2; exit 1; }

echo "== merged vs unsharded"
fail=0
for f in metrics.json metrics.md frames.json curves.json params/params.json params/seq_00000.npz animation/seq_00004.bvh plots/loss.png; do
    if cmp -s "$W/unsharded/$f" "$W/sharded/$f"; then
        echo "identical: $f"
    else
        echo "DIFFERENT: $f"
        fail=1
    fi
done
cat "$W/sharded/metrics.md"
[ $fail = 0 ] && echo "selftest passed: the $SHARDS-shard Slurm run merged to the unsharded result"
exit $fail
