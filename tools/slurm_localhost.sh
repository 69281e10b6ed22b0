#!/usr/bin/env bash
# A single-node Slurm on this machine, for tests/slurm_test.py and CI.
#
#   tools/slurm_localhost.sh [start]   install if missing, configure, start, wait for an idle node
#   tools/slurm_localhost.sh stop      stop slurmd, slurmctld and munged
#   tools/slurm_localhost.sh status    exit 0 when sinfo answers with the node up
#
# start installs Debian's slurm-wlm and munge when they are missing (only as root with apt-get),
# writes a munge key, a one-node slurm.conf (this machine's CPUs and memory from `slurmd -C`,
# proctrack/linuxproc, select/cons_tres, no cgroups, no accounting; state under STATE), starts
# munged, slurmctld and slurmd, and waits until sinfo shows the node idle. A cluster that already
# answers is left as it is (exit 0). An /etc/slurm/slurm.conf this script did not write is never
# replaced. On failure: one line on stderr and exit status 1.
set -euo pipefail

CONF=/etc/slurm/slurm.conf
STATE=${SLURM_LOCALHOST_STATE:-/var/spool/slurm_localhost}
MARK='# written by tools/slurm_localhost.sh'
WAIT_S=60

fail() { echo "slurm_localhost: $*" >&2; exit 1; }

node_state() { timeout 10 sinfo -h -N -o '%T' 2>/dev/null | head -n 1; }

running() { command -v sinfo >/dev/null && [[ "$(node_state)" =~ ^(idle|mixed|allocated|completing)$ ]]; }

install() {
  [[ $EUID -eq 0 ]] || fail "slurm-wlm is not installed and this is not root; install slurm-wlm and munge"
  command -v apt-get >/dev/null || fail "slurm-wlm is not installed and there is no apt-get; install Slurm and munge"
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y -q --no-install-recommends slurm-wlm munge >/dev/null ||
    { apt-get update -q >/dev/null && apt-get install -y -q --no-install-recommends slurm-wlm munge >/dev/null; } ||
    fail "apt-get install slurm-wlm munge failed"
}

start_munge() {
  if munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then return; fi
  mkdir -p /etc/munge /run/munge /var/lib/munge /var/log/munge
  if [[ ! -s /etc/munge/munge.key ]]; then
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
  fi
  chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge
  chmod 0700 /etc/munge && chmod 0400 /etc/munge/munge.key
  runuser -u munge -- /usr/sbin/munged || fail "munged did not start (see /var/log/munge/munged.log)"
}

write_conf() {
  if [[ -e $CONF ]] && ! grep -qF "$MARK" "$CONF"; then
    fail "$CONF exists and was not written by this script; use that cluster or move the file aside"
  fi
  local host node
  host=$(hostname -s)
  node=$(slurmd -C | head -n 1 | sed "s/^NodeName=[^ ]*/NodeName=$host NodeAddr=127.0.0.1/")
  mkdir -p /etc/slurm "$STATE/ctld" "$STATE/d" "$STATE/log"
  cat >"$CONF" <<EOF
$MARK
ClusterName=localhost
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
ReturnToService=2
KillWait=30
StateSaveLocation=$STATE/ctld
SlurmdSpoolDir=$STATE/d
SlurmctldPidFile=$STATE/slurmctld.pid
SlurmdPidFile=$STATE/slurmd.pid
SlurmctldLogFile=$STATE/log/slurmctld.log
SlurmdLogFile=$STATE/log/slurmd.log
$node
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
}

alive() { [[ -s $1 ]] && kill -0 "$(cat "$1")" 2>/dev/null; }

start() {
  if running; then echo "slurm_localhost: already running ($(node_state))"; return; fi
  [[ $EUID -eq 0 ]] || fail "starting slurmctld and slurmd needs root"
  command -v slurmctld >/dev/null && command -v slurmd >/dev/null && command -v munged >/dev/null ||
    install
  start_munge
  write_conf
  alive "$STATE/slurmctld.pid" || slurmctld || fail "slurmctld did not start (see $STATE/log/slurmctld.log)"
  alive "$STATE/slurmd.pid" || slurmd || fail "slurmd did not start (see $STATE/log/slurmd.log)"
  for _ in $(seq "$WAIT_S"); do
    if running; then echo "slurm_localhost: node $(hostname -s) $(node_state)"; return; fi
    sleep 1
  done
  fail "no idle node after ${WAIT_S}s (sinfo: $(node_state); see $STATE/log/)"
}

stop_daemon() {  # pid file: TERM, then wait up to 20 s
  alive "$1" || return 0
  local pid
  pid=$(cat "$1")
  kill "$pid"
  for _ in $(seq 40); do kill -0 "$pid" 2>/dev/null || return 0; sleep 0.5; done
  fail "process $pid ($1) did not stop"
}

stop() {
  stop_daemon "$STATE/slurmd.pid"
  stop_daemon "$STATE/slurmctld.pid"
  stop_daemon /run/munge/munged.pid
  echo "slurm_localhost: stopped"
}

case "${1:-start}" in
  start) start ;;
  stop) stop ;;
  status) running || fail "not running"; echo "slurm_localhost: node $(hostname -s) $(node_state)" ;;
  *) fail "usage: tools/slurm_localhost.sh [start|stop|status]" ;;
esac
