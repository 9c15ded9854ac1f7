#!/bin/bash
# Checks the Slurm path for real on this machine: installs Slurm and MUNGE from the Debian
# packages if needed, starts a one-node cluster (slurmctld + slurmd as root, no systemd, a
# private slurm.conf for this host with 2 CPUs), then through scripts/slurm/submit.sh
#   1. submits scripts/slurm/selftest/adapt.ron as a 2-shard array plus the dependent merge;
#   2. submits the suite scripts/slurm/selftest/suite.ron: its Train stage as a job, the
#      2-shard array depending on it, the merge depending on the array;
#   3. submits adapt.ron again with task 2 failing on purpose: the merge job must be cancelled
#      (its dependency can never be met) and a merge by hand must refuse the missing shard;
# waits for each, and compares the merged outputs byte for byte with unsharded runs.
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
ST=$ROOT/scripts/slurm/selftest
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
# shellcheck disable=SC2317  # called by the EXIT trap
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

fail=0
# check NAME FILE COMPARED-FILES...: an unsharded run, the Slurm run, the comparison.
check() {
    local name=$1 file=$2
    shift 2
    echo "== $name: unsharded reference run"
    "$GRAPH_RUN" "$file" --out "$W/$name/unsharded" --quiet >"$W/$name.unsharded.txt" 2>&1
    echo "== $name: submit.sh with $SHARDS shards"
    local start
    start=$(date +%s)
    GRAPH_RUN=$GRAPH_RUN scripts/slurm/submit.sh "$file" "$W/$name/sharded" "$SHARDS" | tee "$W/$name.submit.txt"
    local jobs
    jobs=$(sed -n 's/^[a-z ]*: \([0-9]*\).*/\1/p' "$W/$name.submit.txt" | paste -sd,)
    echo "queued (job, name, state, dependency):"
    squeue -h -j "$jobs" -o "  %i %j %T %E"
    while squeue -h -j "$jobs" 2>/dev/null | grep -q .; do sleep 2; done
    echo "queue drained after $(($(date +%s) - start)) s"
    for j in ${jobs//,/ }; do
        scontrol show job "$j" | grep -oE "JobId=[0-9]+|ArrayTaskId=[0-9]+|JobName=[^ ]+|JobState=[A-Z]+|Dependency=[^ ]+" | paste -sd' '
    done
    local merge
    merge=$(sed -n 's/^merge job: //p' "$W/$name.submit.txt")
    if ! scontrol show job "$merge" | grep -q "JobState=COMPLETED"; then
        echo "$name: the merge job did not complete" >&2
        cat "$W/$name/sharded"/slurm-*.out >&2
        fail=1
        return
    fi
    for f in "$@"; do
        if cmp -s "$W/$name/unsharded/$f" "$W/$name/sharded/$f"; then
            echo "identical: $f"
        else
            echo "DIFFERENT: $f"
            fail=1
        fi
    done
    cat "$W/$name/sharded/metrics.md"
}

check pipeline "$ST/adapt.ron" metrics.json metrics.md frames.json curves.json params/params.json \
    params/seq_00000.npz animation/seq_00004.bvh plots/loss.png
check suite "$ST/suite.ron" metrics.json metrics.md adapted/metrics.json adapted/frames.json \
    adapted/curves.json adapted/params/params.json
# A failing shard: the merge job is cancelled (its dependency can never be met) and a merge by
# hand refuses the incomplete set of shards.
echo "== a failing shard"
cat >"$W/failing-graph-run" <<FAILING
#!/bin/sh
[ "\${SLURM_ARRAY_TASK_ID:-}" = 2 ] && { echo "task 2 fails on purpose" >&2; exit 1; }
exec "$GRAPH_RUN" "\$@"
FAILING
chmod +x "$W/failing-graph-run"
GRAPH_RUN=$W/failing-graph-run scripts/slurm/submit.sh "$ST/adapt.ron" "$W/failing" "$SHARDS" | tee "$W/failing.submit.txt"
jobs=$(sed -n 's/^[a-z ]*: \([0-9]*\).*/\1/p' "$W/failing.submit.txt" | paste -sd,)
while squeue -h -j "$jobs" 2>/dev/null | grep -q .; do sleep 2; done
merge=$(sed -n 's/^merge job: //p' "$W/failing.submit.txt")
scontrol show job "$merge" | grep -oE "JobId=[0-9]+|JobName=[^ ]+|JobState=[A-Z]+|Reason=[^ ]+" | paste -sd' '
if scontrol show job "$merge" | grep -q "JobState=CANCELLED"; then
    echo "the merge job was cancelled"
else
    echo "the merge job was not cancelled" >&2
    fail=1
fi
if "$GRAPH_RUN" merge "$W/failing" >"$W/failing.merge.txt" 2>&1; then
    echo "a merge by hand accepted the incomplete shards" >&2
    fail=1
else
    grep -E "error|caused by" "$W/failing.merge.txt" | grep -v INFO
fi

[ $fail = 0 ] && echo "selftest passed: the $SHARDS-shard Slurm runs merged to the unsharded results"
exit $fail
