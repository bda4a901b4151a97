#!/usr/bin/env bash
# A real single-node SLURM cluster on this machine, for the cluster tests (tests/test_slurm_cluster.py).
#
#   tests/cluster/slurm_up.sh up     # install slurm-wlm and munge where missing, start, wait until idle
#   tests/cluster/slurm_up.sh down   # stop the daemons (state and logs stay in $LWH_SLURM_DIR)
#   tests/cluster/slurm_up.sh env    # the environment clients need (eval "$(... env)")
#
# Everything lives under $LWH_SLURM_DIR (default /tmp/lwh-slurm): slurm.conf, the daemons'
# state, pid files and logs. Clients find the cluster through SLURM_CONF; the machine's
# /etc/slurm is not touched. One partition, `debug`, holds this host with all its cores and
# memory. Memory limits (sbatch --mem) are enforced by jobacct_gather's OverMemoryKill (no
# cgroups needed); jobs may be requeued (JobRequeue=1); accounting is off (no slurmdbd).
# Needs root (the daemons, and apt-get for the packages); exits 3 where it cannot start a
# cluster, with the reason on stderr, so that the tests skip.
set -euo pipefail

DIR=${LWH_SLURM_DIR:-/tmp/lwh-slurm}
CONF=$DIR/slurm.conf
HOST=$(hostname -s)

cannot() { echo "slurm_up.sh: $*" >&2; exit 3; }

install() {
    if command -v slurmctld >/dev/null && command -v slurmd >/dev/null && command -v munged >/dev/null; then
        return
    fi
    [ "$(id -u)" = 0 ] || cannot "slurm-wlm and munge are not installed and this is not root"
    command -v apt-get >/dev/null || cannot "slurm-wlm and munge are not installed and there is no apt-get"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >"$DIR/apt.log" 2>&1 \
        || { DEBIAN_FRONTEND=noninteractive apt-get update -q >>"$DIR/apt.log" 2>&1 \
             && DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >>"$DIR/apt.log" 2>&1; } \
        || cannot "apt-get install slurm-wlm munge failed (see $DIR/apt.log)"
}

write_conf() {
    local cpus mem
    cpus=$(nproc)
    mem=$(awk '/MemTotal/ {print int($2 / 1024) - 512}' /proc/meminfo)
    mkdir -p "$DIR/state" "$DIR/spool" "$DIR/log"
    cat >"$CONF" <<EOF
ClusterName=lwh
SlurmctldHost=$HOST
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
SlurmctldPort=6817
SlurmdPort=6818
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
JobAcctGatherType=jobacct_gather/linux
JobAcctGatherFrequency=1
JobAcctGatherParams=OverMemoryKill
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
JobRequeue=1
ReturnToService=2
MpiDefault=none
KillWait=10
InactiveLimit=0
MinJobAge=300
SlurmctldTimeout=30
SlurmdTimeout=30
NodeName=$HOST CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$HOST Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
EOF
}

running() { [ -f "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null; }

up() {
    [ "$(id -u)" = 0 ] || cannot "the daemons need root"
    mkdir -p "$DIR"
    install
    write_conf
    export SLURM_CONF=$CONF
    if ! pgrep -x munged >/dev/null; then
        mkdir -p /run/munge && chown munge:munge /run/munge 2>/dev/null || true
        if id munge >/dev/null 2>&1; then
            su -s /bin/sh munge -c "/usr/sbin/munged" 2>"$DIR/log/munged.err" \
                || /usr/sbin/munged --force 2>>"$DIR/log/munged.err" \
                || cannot "munged did not start (see $DIR/log/munged.err)"
        else
            /usr/sbin/munged --force 2>"$DIR/log/munged.err" || cannot "munged did not start"
        fi
    fi
    running "$DIR/slurmctld.pid" || slurmctld -f "$CONF" || cannot "slurmctld did not start (see $DIR/log/slurmctld.log)"
    running "$DIR/slurmd.pid" || slurmd -f "$CONF" || cannot "slurmd did not start (see $DIR/log/slurmd.log)"
    for _ in $(seq 1 60); do
        state=$(sinfo -h -N -o '%t' 2>/dev/null | head -1 || true)
        case "$state" in
            idle|mix|alloc) echo "slurm_up.sh: node $HOST $state (SLURM_CONF=$CONF)"; return 0 ;;
            down*|drain*) scontrol update nodename="$HOST" state=resume >/dev/null 2>&1 || true ;;
        esac
        sleep 1
    done
    cannot "the node did not become idle in 60 s (sinfo: ${state:-no answer}; see $DIR/log)"
}

down() {
    export SLURM_CONF=$CONF
    for daemon in slurmd slurmctld; do
        if running "$DIR/$daemon.pid"; then
            kill "$(cat "$DIR/$daemon.pid")" || true
        fi
    done
    for _ in $(seq 1 20); do
        running "$DIR/slurmd.pid" || running "$DIR/slurmctld.pid" || return 0
        sleep 0.5
    done
    echo "slurm_up.sh: the daemons did not stop in 10 s" >&2
    return 1
}

case "${1:-up}" in
    up) up ;;
    down) down ;;
    env) echo "export SLURM_CONF=$CONF" ;;
    *) echo "usage: $0 up|down|env" >&2; exit 2 ;;
esac
