#!/usr/bin/env bash
# The cluster check (docs/cluster.md): the tiny study (config/test.yaml) through
# profiles/slurm on a one-node SLURM that this script brings up and takes down
# itself, run exactly as docs/cluster.md tells a user to, then checked:
#   1. every submitted job (scontrol show job) carries the edited account and
#      partition (the node's default partition and no account would both show),
#      a memory request and a time limit;
#   2. no job failed and snakemake exited 0;
#   3. results/tables/runs.parquet equals a local `--cores 2` run of the same
#      config in every column but timing (tests/cluster/compare_runs.py);
#   4. a second invocation after deleting one run's outputs resubmits only the
#      batch job holding that run, which relaxes it alone (the docs' "resuming" step);
#   5. a relaxation (batch) job the cluster cancels is resubmitted with twice its
#      memory and time limit (retries: 1, umbrella.pipeline.rulefuncs.batch_resources);
#   6. a batch job of 40 relaxations at the paper's resolution
#      (tests/cluster/batch_target.yaml) spends >= 50 % of its run time in its
#      relaxations' own work (check_cluster.py jobs, FLOOR_BUSY: a batch that
#      batches), and the fraction is reported against issue 31's 70 % target
#      (TARGET_BUSY; a speed goal, measured, not gated); the fraction of every
#      batch job is printed.
# Needs root (munged runs as user munge, slurmd as root); installs slurm-wlm and
# munge from Debian when missing.  Daemons, state and logs live in one temp dir
# (SLURM_CONF points there, own ports, own munge socket); the daemons it started
# are stopped by pid on exit.  Usage: bash tests/cluster/slurm_local.sh
set -euo pipefail
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
ACCOUNT=umbrella_acct        # what a user writes into the profile copy
PARTITION=umbrella_part      # not the node's default partition ("debug")
PIDS=()
SLURM_DIR=""
CONF_LINK=""
PASSED=0
FAILED=0

log() { echo "[slurm_local] $*" >&2; }

install_slurm() {
    local need=()
    command -v slurmctld >/dev/null || need+=(slurm-wlm)
    command -v munged >/dev/null || need+=(munge)
    if [ ${#need[@]} -gt 0 ]; then
        log "installing ${need[*]}"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
    fi
}

free_port() {
    python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# stop what we started, newest first, by pid; keep the temp dir on failure
cleanup() {
    local rc=$?
    local i
    # no job of ours may outlive slurmd (SLURM_CONF is ours: only our jobs)
    if [ -n "${SLURM_CONF:-}" ]; then squeue -h -t PD,R,CG -o %i 2>/dev/null | xargs -r scancel 2>/dev/null || true; fi
    for ((i = ${#PIDS[@]} - 1; i >= 0; i--)); do
        kill "${PIDS[i]}" 2>/dev/null || true
    done
    for ((i = ${#PIDS[@]} - 1; i >= 0; i--)); do
        wait "${PIDS[i]}" 2>/dev/null || true
    done
    if [ -n "$CONF_LINK" ] && [ -L "$CONF_LINK" ]; then rm -f "$CONF_LINK"; fi
    if [ -n "$SLURM_DIR" ]; then
        if [ "$rc" -eq 0 ] && [ -z "${KEEP_SLURM_DIR:-}" ]; then
            rm -rf "$SLURM_DIR"
        else
            log "left $SLURM_DIR (daemon logs under log/)"
        fi
    fi
    exit "$rc"
}

# munged + slurmctld + slurmd in $SLURM_DIR; exports SLURM_CONF
start_slurm() {
    SLURM_DIR=$(mktemp -d /tmp/umbrella-slurm.XXXXXX)
    chmod 755 "$SLURM_DIR"
    local d=$SLURM_DIR host cpus mem
    mkdir -p "$d"/{munge,run,state,spool,log}
    host=$(hostname -s)
    cpus=$(nproc)
    # what slurmd detects, less 5 % so the node is never drained for low memory
    mem=$(slurmd -C | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p')
    mem=$((mem * 95 / 100))

    # munge: own key (private dir), socket and pid (a dir everyone may enter)
    chown munge:munge "$d/munge" "$d/run"
    chmod 700 "$d/munge"
    setpriv --reuid=munge --regid=munge --init-groups \
        mungekey --create --keyfile="$d/munge/munge.key" >/dev/null
    setpriv --reuid=munge --regid=munge --init-groups \
        munged -F --key-file="$d/munge/munge.key" --socket="$d/run/munge.socket" \
        --pid-file="$d/run/munged.pid" --log-file="$d/munge/munged.log" \
        --seed-file="$d/munge/munged.seed" 2>"$d/log/munged.out" &
    PIDS+=($!)
    local i
    for i in $(seq 50); do [ -S "$d/run/munge.socket" ] && break; sleep 0.2; done
    [ -S "$d/run/munge.socket" ] || { log "munged did not start"; cat "$d/log/munged.out" >&2; return 1; }

    cat >"$d/slurm.conf" <<EOF
ClusterName=umbrella
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$(free_port)
SlurmdPort=$(free_port)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$d/run/munge.socket
StateSaveLocation=$d/state
SlurmdSpoolDir=$d/spool
SlurmctldPidFile=$d/slurmctld.pid
SlurmdPidFile=$d/slurmd.pid
SlurmctldLogFile=$d/log/slurmctld.log
SlurmdLogFile=$d/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU_Memory
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
# finished jobs stay listed (scontrol show job, squeue) for the checks
MinJobAge=3600
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
PartitionName=$PARTITION Nodes=ALL Default=NO MaxTime=INFINITE State=UP
EOF
    export SLURM_CONF="$d/slurm.conf"
    # Job steps must find it without SLURM_CONF too: the plugin's group jobs
    # clear SLURM_* before their inner srun, which then reads
    # /etc/slurm/slurm.conf.  In the private mount namespace main() made, a
    # bind mount over /etc/slurm that nothing outside sees; else a symlink,
    # only where there is no slurm.conf (removed again on exit).
    mkdir -p "$d/etc" /etc/slurm
    if [ -n "${UMBRELLA_SLURM_NS:-}" ]; then
        cp -a /etc/slurm/. "$d/etc/" 2>/dev/null || true
        ln -sf "$d/slurm.conf" "$d/etc/slurm.conf"
        mount --bind "$d/etc" /etc/slurm
    elif [ ! -e /etc/slurm/slurm.conf ]; then
        ln -s "$d/slurm.conf" /etc/slurm/slurm.conf
        CONF_LINK=/etc/slurm/slurm.conf
    else
        log "/etc/slurm/slurm.conf exists and no private mount namespace (unshare): not touching it"
        return 1
    fi
    slurmctld -D -f "$SLURM_CONF" >"$d/log/slurmctld.out" 2>&1 &
    PIDS+=($!)
    slurmd -D -f "$SLURM_CONF" >"$d/log/slurmd.out" 2>&1 &
    PIDS+=($!)
    for i in $(seq 60); do
        sinfo -h -N -o "%T" 2>/dev/null | grep -q -E "^idle" && break
        sleep 1
    done
    if ! sinfo -h -N -o "%T" 2>/dev/null | grep -q -E "^idle"; then
        log "node not idle after 60 s:"; sinfo -N >&2 || true
        tail -20 "$d/log/slurmctld.log" "$d/log/slurmd.log" >&2 || true
        return 1
    fi
    log "SLURM up: $(sinfo -h -N -o '%N %c CPUs %m MB %T' | sed -n 1p) (SLURM_CONF=$SLURM_CONF)"
}

# one check: its command's exit status counts it passed or failed
check() {
    local what=$1; shift
    if "$@"; then PASSED=$((PASSED + 1)); log "ok: $what"
    else FAILED=$((FAILED + 1)); log "FAILED: $what"; fi
}

# the id of a pending job of ours other than $1, waiting up to 2 min for one
pending_job() {
    local i j
    for i in $(seq 240); do
        j=$(squeue -h -t PD -o %i | grep -v -x -- "${1:-none}" | sed -n 1p || true)
        if [ -n "$j" ]; then echo "$j"; return 0; fi
        sleep 0.5
    done
    return 1
}

# step 5: with the partition DOWN, a relaxation's job waits; cancel it (as a
# cluster that killed it would end it), then let snakemake's retry run; writes
# "FIRST SECOND" job ids to $SLURM_DIR/retry.jobs
cancelled_once() {
    local prof=$1 cfg=$2 dir=$3 target=$4 pid first second rc=0
    scontrol update PartitionName="$PARTITION" State=DOWN
    snakemake --profile "$prof" --configfile "$cfg" --directory "$dir" --slurm-status-command squeue \
        --slurm-keep-successful-logs "$target" >"$SLURM_DIR/log/retry.log" 2>&1 &
    pid=$!
    if first=$(pending_job); then
        scancel "$first"
        second=$(pending_job "$first") || rc=1
    else
        rc=1
    fi
    scontrol update PartitionName="$PARTITION" State=UP
    wait "$pid" || rc=1
    if [ "$rc" -ne 0 ]; then tail -40 "$SLURM_DIR/log/retry.log" >&2; return 1; fi
    echo "$first $second" >"$SLURM_DIR/retry.jobs"
}

# run a snakemake invocation, output to log/NAME.log; prints its wall seconds
timed() {
    local name=$1; shift
    local t0 rc=0
    echo "$name load before: $(cut -d' ' -f1-3 /proc/loadavg)" >>"$SLURM_DIR/times"
    t0=$(date +%s.%N)
    "$@" >"$SLURM_DIR/log/$name.log" 2>&1 || rc=$?
    python3 -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.0f}')" "$t0" "$(date +%s.%N)" \
        >"$SLURM_DIR/$name.seconds"
    echo "$name: $(cat "$SLURM_DIR/$name.seconds") s, rc $rc, load after: $(cut -d' ' -f1-3 /proc/loadavg)" \
        >>"$SLURM_DIR/times"
    if [ "$rc" -ne 0 ]; then tail -40 "$SLURM_DIR/log/$name.log" >&2; fi
    return "$rc"
}

main() {
    if [ "$(id -u)" -ne 0 ]; then
        if command -v sudo >/dev/null && sudo -n true 2>/dev/null; then
            exec sudo -E --preserve-env=PATH bash "${BASH_SOURCE[0]}" "$@"
        fi
        echo "cluster: 0 passed, 1 failed (needs root or sudo: starts munged and slurmd)" >&2
        exit 1
    fi
    install_slurm
    if [ -z "${UMBRELLA_SLURM_NS:-}" ] && unshare --mount --propagation private true 2>/dev/null; then
        # a private mount namespace for the /etc/slurm bind mount (start_slurm)
        UMBRELLA_SLURM_NS=1 exec unshare --mount --propagation private bash "${BASH_SOURCE[0]}" "$@"
    fi
    trap cleanup EXIT
    trap 'exit 143' TERM INT HUP
    cd "$REPO"
    # the caller's virtual environment (again: sudo resets PATH), else the repo's
    if [ -n "${VIRTUAL_ENV:-}" ] && [ -f "$VIRTUAL_ENV/bin/activate" ]; then . "$VIRTUAL_ENV/bin/activate"
    elif [ -f .venv/bin/activate ]; then . .venv/bin/activate; fi
    export MPLBACKEND=Agg
    start_slurm
    local d=$SLURM_DIR cfg=config/test.yaml
    local prof=$d/profile local_dir=$d/local cluster_dir=$d/cluster

    # docs/cluster.md step 1: a copy of profiles/slurm with the account and partition edited
    cp -r profiles/slurm "$prof"
    sed -i "s/\"your_account\"/\"$ACCOUNT\"/; s/\"your_partition\"/\"$PARTITION\"/" "$prof/config.yaml"
    check "profile copy differs from profiles/slurm in exactly the 2 EDIT lines" \
        test "$(diff profiles/slurm/config.yaml "$prof/config.yaml" | grep -c '^>')" -eq 2

    # the reference: the same study locally, back to back with the SLURM run
    check "local run (--cores 2)" \
        timed local snakemake --cores 2 --configfile "$cfg" --directory "$local_dir" --quiet rules
    # docs/cluster.md step 2: run (this cluster has no accounting: squeue); keep
    # every job's SLURM log, which the group checks read
    check "SLURM run (--profile, exit 0)" \
        timed slurm snakemake --profile "$prof" --configfile "$cfg" --directory "$cluster_dir" \
        --slurm-status-command squeue --slurm-keep-successful-logs
    # (dry runs with the profile's execution setting: the outputs are up to date for the
    # batch rules that made them)
    local batch_cfg
    batch_cfg=$(sed -n 's/^config: \["\(relax_batch=[0-9]*\)"\]$/\1/p' "$prof/config.yaml")
    check "SLURM run's outputs (tests/check_outputs.py)" \
        python tests/check_outputs.py "$cluster_dir" --config "${batch_cfg:?profile sets no relax_batch}"

    # docs/cluster.md step 5, resuming: as if one relaxation and everything
    # after it had not run (a lone missing intermediate whose products are up
    # to date is not redone), run the same command again: exactly one new
    # SLURM job, nothing else resubmitted
    local before after row
    before=$(scontrol show job -o | grep -c '^JobId=' || true)
    row=$(find "$cluster_dir/results/runs" -name '*.row.parquet' | sort | sed -n 1p)  # (head would end sort early: SIGPIPE under pipefail)
    rm -f "$row" "${row%.row.parquet}.positions.parquet" "$cluster_dir/results/tables/runs.parquet"
    check "resumed SLURM run (same command, exit 0)" \
        timed resume snakemake --profile "$prof" --configfile "$cfg" --directory "$cluster_dir" \
        --slurm-status-command squeue --slurm-keep-successful-logs
    after=$(scontrol show job -o | grep -c '^JobId=' || true)
    # one relaxation job: the batch holding the lost run.  (Snakemake touches every output of a
    # finished job, the kept members' too: what was made from them -- their gap profiles -- runs
    # again; no other relaxation does.)
    local new_relax
    new_relax=$(scontrol show job -o | awk -v b="$before" '{split($1, a, "="); if (a[2] > b) print}' \
        | grep -c -E 'StdOut=[^ ]*/(rule_relax|group_relaxations)' || true)
    check "resume submitted exactly 1 relaxation job, a batch ($before -> $after SLURM jobs, $new_relax relaxing)" \
        test "$new_relax" -eq 1 -a "$(scontrol show job -o | awk -v b="$before" '{split($1, a, "="); if (a[2] > b) print}' \
        | grep -c 'StdOut=[^ ]*/rule_relax_batch_' || true)" -eq 1
    check "resume rewrote the lost run" test -s "$row"
    check "the resumed batch relaxed only the lost run and kept its other members" \
        grep -q -E "batch: 1 of [0-9]+ runs relaxed, [1-9][0-9]* kept" \
        $(grep -l -F "${row#"$cluster_dir"/}: relaxed" "$cluster_dir"/results/logs/batches/*.log)

    # the measured target: one batch job of 40 relaxations at the paper's resolution
    # (tests/cluster/batch_target.yaml), its jobs' ids FIRST-LAST for check_cluster.py
    local first last
    first=$(($(scontrol show job -o | sed -n 's/^JobId=\([0-9]*\) .*/\1/p' | sort -n | tail -1) + 1))
    check "batch target run (40 relaxations at 2,000 points/surface, exit 0)" \
        timed target snakemake --profile "$prof" --configfile tests/cluster/batch_target.yaml \
        --directory "$d/target" --slurm-status-command squeue --slurm-keep-successful-logs \
        results/tables/runs.parquet
    last=$(scontrol show job -o | sed -n 's/^JobId=\([0-9]*\) .*/\1/p' | sort -n | tail -1)

    check "every SLURM job: account, partition, memory, time limit, COMPLETED 0:0; batch and group jobs' size; the target's batch job >= 50 % relaxing (70 % target reported)" \
        python tests/cluster/check_cluster.py jobs "$ACCOUNT" "$PARTITION" "$prof/config.yaml" "$first-$last"
    check "runs.parquet: SLURM == local in every column but timing" \
        python tests/cluster/check_cluster.py runs "$local_dir" "$cluster_dir"

    # step 5 (after the checks of every job: this one ends CANCELLED on purpose)
    row=$(find "$cluster_dir/results/runs/baseline" -name '*.row.parquet' | sort | tail -1)  # a batch member
    rm -f "$row" "${row%.row.parquet}.positions.parquet"
    check "a cancelled relaxation job is resubmitted (retries: 1) and its retry completes" \
        cancelled_once "$prof" "$cfg" "$cluster_dir" "${row#"$cluster_dir"/}"
    check "the retry asked for twice the memory and time limit" \
        python tests/cluster/check_cluster.py retry batch $(cat "$d/retry.jobs" 2>/dev/null || echo none none)

    cat "$d/times" >&2
    log "tiny study wall time: local --cores 2 $(cat "$d/local.seconds") s, SLURM $(cat "$d/slurm.seconds") s"
    if [ -n "${CLUSTER_TIMES:-}" ]; then cp "$d/times" "$CLUSTER_TIMES"; fi
    echo "cluster: $PASSED passed, $FAILED failed"
    [ "$FAILED" -eq 0 ]
}

if [[ "${BASH_SOURCE[0]}" == "$0" ]]; then
    main "$@"
fi
