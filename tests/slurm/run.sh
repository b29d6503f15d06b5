#!/usr/bin/env bash
# Proves profiles/slurm on a real SLURM cluster: a throwaway one-node cluster on this machine
# (controller and node on the loopback address), then the smoke DAG through the profile.
#   bash tests/slurm/run.sh        (as root, Debian 12; idempotent; tests/slurm/README.md)
# Steps: install slurm-wlm + munge if missing; start munged, slurmctld, slurmd; build .venv-slurm
# (layered on .venv, adds snakemake-executor-plugin-slurm); run the smoke DAG from a clean results
# folder; assert the outputs and that jobs really went through sbatch. The daemons it started are
# stopped on exit, whatever happened.
# Environment knobs:
#   SLURM_TEST_DIR           work folder for slurm.conf, state, daemon and snakemake logs
#                            (default /tmp/alter-slurm-test, wiped at each start)
#   SLURM_TEST_PLUGIN        pip requirement for the plugin (default snakemake-executor-plugin-slurm)
set -Eeuo pipefail

T0=$(date +%s)
ROOT=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")/../.." && pwd)
HERE=$ROOT/tests/slurm
VENV=$ROOT/.venv
SVENV=$ROOT/.venv-slurm
WORK=${SLURM_TEST_DIR:-/tmp/alter-slurm-test}
PARTITION=cpu # the profile's default slurm_partition
CTLD_PORT=6817
SLURMD_PORT=6818
PLUGIN=${SLURM_TEST_PLUGIN:-snakemake-executor-plugin-slurm}
OUTPUTS=(
    results/smoke/eval/hardware/summary.json
    results/smoke/tables/hardware.tex
    results/smoke/figures/hardware.pdf
)
# The default location, not a private path: the plugin's job step (snakemake-executor-plugin-slurm-
# jobstep) drops every SLURM_* variable but a few, SLURM_CONF included, before its inner `srun`.
CONF=/etc/slurm/slurm.conf
CONF_MARK="# Written by tests/slurm/run.sh"
export SLURM_CONF=$CONF

STEPS=()
STEP=""
STEP_T0=$T0
STARTED_MUNGED=0
STARTED_SLURM=0
MADE_POLICY=0
WROTE_CONF=0
STEPD_BEFORE=""
SMK_PID=""
TAIL_PID=""
NOTES=()

log() { printf '[slurm-test] %s\n' "$*"; }
die() {
    printf '[slurm-test] ERROR: %s\n' "$*" >&2
    exit 1
}
step() {
    end_step
    STEP=$1
    STEP_T0=$(date +%s)
    log "== $STEP"
}
end_step() {
    if [ -n "$STEP" ]; then
        STEPS+=("$(printf '%-44s %5ss' "$STEP" $(($(date +%s) - STEP_T0)))")
    fi
    STEP=""
}

# True if pid file $1 names a live process whose command is $2.
alive() {
    local pid
    [ -s "$1" ] || return 1
    pid=$(cat "$1")
    [ -n "$pid" ] && [ "$(cat "/proc/$pid/comm" 2>/dev/null)" = "$2" ]
}

# Pids of the live processes whose command is $1 (from /proc: procps may be absent).
pids_named() {
    local d
    for d in /proc/[0-9]*; do
        [ "$(cat "$d/comm" 2>/dev/null)" = "$1" ] && echo "${d#/proc/}"
    done
    return 0
}

# Stop the process recorded in pid file $1 (command name $2): TERM, then KILL after 15 s.
stop_pid() {
    local pid i
    alive "$1" "$2" || return 0
    pid=$(cat "$1")
    kill -TERM "$pid" 2>/dev/null || true
    for i in $(seq 1 30); do
        kill -0 "$pid" 2>/dev/null || return 0
        sleep 0.5
    done
    log "$2 ($pid) ignored TERM: killing it"
    kill -KILL "$pid" 2>/dev/null || true
}

stop_cluster() {
    if [ "$STARTED_SLURM" = 1 ]; then
        # Jobs left by a failed run would outlive slurmd (slurmstepd is its own process).
        if alive "$WORK/slurmctld.pid" slurmctld; then
            scancel --full --quiet --partition "$PARTITION" 2>/dev/null || true
            for _ in $(seq 1 20); do
                [ -z "$(squeue -h -t running,completing -o %i 2>/dev/null)" ] && break
                sleep 0.5
            done
        fi
        stop_pid "$WORK/slurmd.pid" slurmd
        stop_pid "$WORK/slurmctld.pid" slurmctld
        log "stopped slurmd and slurmctld"
        # A job step daemon that outlived them was started by this cluster's slurmd: end it by pid.
        local pid
        for pid in $(pids_named slurmstepd); do
            case " $STEPD_BEFORE " in *" $pid "*) continue ;; esac
            log "ending leftover slurmstepd $pid"
            kill -KILL "$pid" 2>/dev/null || true
        done
    fi
    if [ "$WROTE_CONF" = 1 ]; then
        rm -f "$CONF"
    fi
    if [ "$STARTED_MUNGED" = 1 ]; then
        stop_pid /run/munge/munged.pid munged
        log "stopped munged"
    fi
}

on_exit() {
    local rc=$?
    set +e
    trap - ERR
    end_step
    [ "$MADE_POLICY" = 1 ] && rm -f /usr/sbin/policy-rc.d
    if [ -n "$SMK_PID" ] && kill -0 "$SMK_PID" 2>/dev/null; then
        # Interrupted: TERM makes snakemake wait for its running jobs, cancelling them ends it.
        log "stopping snakemake ($SMK_PID) and cancelling its SLURM jobs"
        kill -TERM "$SMK_PID" 2>/dev/null
        scancel --quiet --partition "$PARTITION" 2>/dev/null
        for _ in $(seq 1 60); do
            kill -0 "$SMK_PID" 2>/dev/null || break
            sleep 0.5
        done
        if kill -0 "$SMK_PID" 2>/dev/null; then
            kill -KILL "$SMK_PID" 2>/dev/null
            wait "$SMK_PID" 2>/dev/null
            # Killed, it left its locks on the working directory: the next run would refuse.
            (cd "$ROOT" && "$SVENV/bin/python" -m snakemake --unlock --config scale=smoke \
                >/dev/null 2>&1)
        fi
    fi
    [ -n "$TAIL_PID" ] && kill "$TAIL_PID" 2>/dev/null
    STEP="7. stop the daemons started here"
    STEP_T0=$(date +%s)
    stop_cluster
    end_step
    echo
    echo "==================== SLURM profile test: summary ===================="
    for s in "${STEPS[@]}"; do echo "  $s"; done
    for n in "${NOTES[@]}"; do echo "  * $n"; done
    echo "  work folder (copy of slurm.conf, daemon and snakemake logs): $WORK"
    if [ "$rc" = 0 ]; then
        echo "  RESULT: PASS    total wall time $(($(date +%s) - T0))s"
    else
        echo "  RESULT: FAIL (exit $rc)    total wall time $(($(date +%s) - T0))s"
    fi
    echo "======================================================================"
    exit "$rc"
}
trap on_exit EXIT
trap 'exit 130' INT
trap 'exit 143' TERM
trap 'printf "[slurm-test] ERROR: line %s: %s failed\n" "$LINENO" "$BASH_COMMAND" >&2' ERR

case "$WORK" in /?*/?*) ;; *) die "SLURM_TEST_DIR must be an absolute path below a folder: $WORK" ;; esac
[ "$(id -u)" = 0 ] || die "run as root (it installs packages and starts munged, slurmctld, slurmd)"
[ -x "$VENV/bin/python" ] || die "$VENV is missing: run 'make setup' first"

# ---------------------------------------------------------------------------------------------
step "1. Debian packages slurm-wlm, munge"
missing=()
for p in slurm-wlm munge; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
    log "installing ${missing[*]}"
    # Keep the packages' maintainer scripts from starting daemons: this script starts its own.
    if [ ! -e /usr/sbin/policy-rc.d ]; then
        printf '#!/bin/sh\nexit 101\n' >/usr/sbin/policy-rc.d
        chmod 0755 /usr/sbin/policy-rc.d
        MADE_POLICY=1
    fi
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >"/tmp/slurm-test-apt.log" 2>&1 ||
        {
            tail -n 30 /tmp/slurm-test-apt.log >&2
            die "apt-get install failed"
        }
    if [ "$MADE_POLICY" = 1 ]; then
        rm -f /usr/sbin/policy-rc.d
        MADE_POLICY=0
    fi
else
    log "already installed"
fi
log "slurm-wlm $(dpkg-query -W -f='${Version}' slurm-wlm), munge $(dpkg-query -W -f='${Version}' munge)"

# ---------------------------------------------------------------------------------------------
step "2. munge key and munged"
install -d -o munge -g munge -m 0700 /etc/munge /var/lib/munge /var/log/munge
install -d -o munge -g munge -m 0755 /run/munge
if [ ! -s /etc/munge/munge.key ]; then
    log "creating /etc/munge/munge.key"
    if command -v mungekey >/dev/null; then
        rm -f /etc/munge/munge.key
        mungekey --create --keyfile=/etc/munge/munge.key
    else
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    fi
fi
chown munge:munge /etc/munge/munge.key
chmod 0400 /etc/munge/munge.key
if munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1; then
    log "munged is already running (not started here: left running)"
else
    runuser -u munge -- /usr/sbin/munged
    STARTED_MUNGED=1
    for _ in $(seq 1 20); do
        munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1 && break
        sleep 0.5
    done
    munge -n </dev/null | unmunge >/dev/null || die "munged does not answer (see /var/log/munge/munged.log)"
    log "munged started (pid $(cat /run/munge/munged.pid))"
fi

# ---------------------------------------------------------------------------------------------
step "3. slurm.conf, slurmctld, slurmd"
# A previous run that was killed hard may have left its daemons: stop those (by their pid files).
stop_pid "$WORK/slurmd.pid" slurmd
stop_pid "$WORK/slurmctld.pid" slurmctld
rm -rf "$WORK"
mkdir -p "$WORK/state/ctld" "$WORK/state/d"
if [ -e "$CONF" ] && ! head -n 1 "$CONF" | grep -qF "$CONF_MARK"; then
    die "$CONF exists and was not written by this script: not overwriting a real cluster's config"
fi
HOST=$(hostname -s)
CPUS=$(nproc)
# The memory slurmd itself detects: configuring more would drain the node.
MEM_MB=$(slurmd -C 2>/dev/null | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p' | head -n 1)
[ -n "$MEM_MB" ] || MEM_MB=$(($(sed -n 's/^MemTotal: *\([0-9]*\) kB/\1/p' /proc/meminfo) / 1024))
sed -e "s|@HOST@|$HOST|g" -e "s|@CPUS@|$CPUS|g" -e "s|@MEM_MB@|$MEM_MB|g" -e "s|@WORK@|$WORK|g" \
    -e "s|@PARTITION@|$PARTITION|g" -e "s|@CTLD_PORT@|$CTLD_PORT|g" \
    -e "s|@SLURMD_PORT@|$SLURMD_PORT|g" "$HERE/slurm.conf.in" >"$WORK/slurm.conf"
mkdir -p "$(dirname "$CONF")"
WROTE_CONF=1
{
    echo "$CONF_MARK (removed when it ends); template tests/slurm/slurm.conf.in"
    cat "$WORK/slurm.conf"
} >"$CONF"
log "node $HOST: CPUs=$CPUS RealMemory=$MEM_MB, partition $PARTITION; config $CONF"
STEPD_BEFORE=$(pids_named slurmstepd | tr '\n' ' ')
STARTED_SLURM=1
slurmctld -c -f "$CONF"
slurmd -f "$CONF"
state=""
for _ in $(seq 1 60); do
    state=$(sinfo -h -n "$HOST" -o %T 2>/dev/null || true)
    [ "$state" = idle ] && break
    sleep 1
done
if [ "$state" != idle ]; then
    tail -n 20 "$WORK/slurmctld.log" "$WORK/slurmd.log" >&2 || true
    die "node $HOST is '${state:-not reported}' after 60 s, not idle"
fi
sinfo
# The cluster by itself, before snakemake: one step through srun.
out=$(timeout 60 srun -p "$PARTITION" -n 1 -t 1 hostname) || die "srun hostname failed"
log "srun hostname -> $out"

# ---------------------------------------------------------------------------------------------
step "4. .venv-slurm (snakemake-executor-plugin-slurm)"
pyver() { "$1" -c 'import platform; print(platform.python_version())' 2>/dev/null || true; }
if [ -e "$SVENV" ] && [ "$(pyver "$SVENV/bin/python")" != "$(pyver "$VENV/bin/python")" ]; then
    log "$SVENV does not match .venv's python: rebuilding it"
    rm -rf "$SVENV"
fi
if [ ! -x "$SVENV/bin/python" ]; then
    # From the project venv's python: the same base interpreter as .venv.
    "$VENV/bin/python" -m venv "$SVENV"
fi
SITE=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
SSITE=$("$SVENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
# addsitedir (not a bare path line) so that .venv's own .pth files (the editable alter) apply too.
echo "import site; site.addsitedir('$SITE')" >"$SSITE/_alter_project_venv.pth"
# Installed, and every requirement of the plugins met by what is importable (.venv may have moved on)?
plugins_ok() {
    "$SVENV/bin/python" - <<'EOF'
import importlib.metadata as md
from packaging.requirements import Requirement
for name in ("snakemake-executor-plugin-slurm", "snakemake-executor-plugin-slurm-jobstep"):
    for line in md.distribution(name).requires or []:
        req = Requirement(line)
        if req.marker is None or req.marker.evaluate({"extra": ""}):
            assert req.specifier.contains(md.version(req.name), prereleases=True), line
EOF
}
if plugins_ok 2>/dev/null; then
    log "plugin already installed"
else
    # Pin everything .venv has, so that pip adds the plugin and changes (or shadows) nothing: it
    # picks the newest plugin release that works with the installed snakemake.
    "$VENV/bin/python" - >"$WORK/constraints.txt" <<'EOF'
import importlib.metadata as md
seen = set()
for d in md.distributions():
    name = d.metadata["Name"]
    if name and name.lower() not in seen:
        seen.add(name.lower())
        print(f"{name}=={d.version}")
EOF
    "$SVENV/bin/python" -m pip install -q --disable-pip-version-check --upgrade \
        -c "$WORK/constraints.txt" "$PLUGIN"
    plugins_ok || die "the installed plugins do not fit .venv's packages"
fi
"$SVENV/bin/python" - "$SITE" "$SSITE" <<'EOF'
import importlib.metadata as md, os, sys
site, ssite = map(os.path.realpath, sys.argv[1:])
import snakemake
# snakemake itself must be the project's, not a copy pip put into .venv-slurm.
where = os.path.realpath(snakemake.__file__)
assert where.startswith(site + os.sep), f"snakemake imported from {where}, not from {site}"
own = sorted(
    f"{d.metadata['Name']} {d.version}"
    for d in md.distributions(path=[ssite])
    if d.metadata["Name"].lower() not in ("pip", "setuptools", "wheel")
)
print("[slurm-test] snakemake", md.version("snakemake"), "from .venv; .venv-slurm adds:", ", ".join(own))
EOF

# ---------------------------------------------------------------------------------------------
step "5. smoke DAG through profiles/slurm"
cd "$ROOT"
rm -rf results/smoke paper/build/smoke
# Jobs inherit this environment (sbatch --export=ALL): `alter` comes from .venv.
export PATH="$VENV/bin:$PATH"
# What is specific to this cluster goes on the command line, not into the profile:
# --default-resources replaces the profile's whole list, so every key is given again, sized for a
# node of $CPUS CPUs (no slurm_account: there is no accounting, sbatch runs without -A);
# --slurm-status-command squeue because `sacct` fails without slurmdbd ("accounting storage is
# disabled"); a short first status check and kept job logs for the assertions below.
# In the background, so that a signal to this script is handled at once (see on_exit).
smk_rc=0
: >"$WORK/snakemake.log"
# The profile sends training and evaluation rules to a "gpu" partition with one GPU each; this
# one-node cluster has neither, so those rules are pointed at its CPU partition here.
gpu_overrides=()
for rule in pretrain_base adapt distill_replay select_checkpoint eval_base eval_coord eval_source; do
    gpu_overrides+=("$rule:slurm_partition=$PARTITION" "$rule:gpu=0" "$rule:cpus_per_task=1"
                    "$rule:mem_mb=1000" "$rule:runtime=10")
done
PYTHONUNBUFFERED=1 "$SVENV/bin/python" -m snakemake --profile profiles/slurm --config scale=smoke \
    --default-resources "slurm_partition=$PARTITION" runtime=10 mem_mb=1000 cpus_per_task=1 \
    --set-resources "${gpu_overrides[@]}" \
    --slurm-status-command squeue --slurm-init-seconds-before-status-checks 8 \
    --slurm-keep-successful-logs --latency-wait 10 >>"$WORK/snakemake.log" 2>&1 &
SMK_PID=$!
tail -n +1 -f --pid="$SMK_PID" "$WORK/snakemake.log" &
TAIL_PID=$!
wait "$SMK_PID" || smk_rc=$?
SMK_PID=""
wait "$TAIL_PID" || true
TAIL_PID=""
[ "$smk_rc" = 0 ] || die "snakemake exited $smk_rc (log: $WORK/snakemake.log)"

# ---------------------------------------------------------------------------------------------
step "6. assertions"
for f in "${OUTPUTS[@]}"; do
    [ -s "$f" ] || die "missing output $f"
    log "ok: $f"
done
mapfile -t jobids < <(sed -n 's/.*has been submitted with SLURM jobid \([0-9][0-9]*\).*/\1/p' \
    "$WORK/snakemake.log")
if [ "${#jobids[@]}" -eq 0 ]; then
    die "no job went through sbatch: every rule in the smoke DAG ran locally (all are localrules" \
        "in the Snakefile); hardware_trials must not be one"
fi
for id in "${jobids[@]}"; do
    rec=$(grep -E "(^| )JobId=$id " "$WORK/jobcomp.log" || true)
    [ -n "$rec" ] || die "SLURM has no completion record for job $id"
    jstate=$(sed -n 's/.*JobState=\([A-Z_]*\).*/\1/p' <<<"$rec")
    jname=$(sed -n 's/.* Name=\([^ ]*\) .*/\1/p' <<<"$rec")
    jnode=$(sed -n 's/.*NodeList=\([^ ]*\).*/\1/p' <<<"$rec")
    [ "$jstate" = COMPLETED ] || die "SLURM job $id ended $jstate, not COMPLETED"
    rule=$(sed -n "s|.*submitted with SLURM jobid $id (log: .*/rule_\([^/]*\)/.*|\1|p" \
        "$WORK/snakemake.log" | head -n 1)
    log "ok: SLURM job $id (${rule:-?}) COMPLETED on $jnode, job name $jname"
    NOTES+=("SLURM job $id: rule ${rule:-?}, COMPLETED on $jnode")
done
NOTES+=("${#jobids[@]} job(s) submitted with sbatch; outputs present: ${OUTPUTS[*]}")
end_step
