#!/bin/sh
# Check systemd/pam-rt.service with `systemd-analyze verify` and fail on ANY output
# (verify exits 0 on warnings such as unknown keys or a missing ExecStart binary).
#
# The unit's ExecStart points at the installed path (/opt/pam-rt/venv/bin/pam-rt), which
# does not exist in a checkout or CI: the check verifies a copy whose ExecStart names the
# pam-rt found on PATH (or $PAM_RT_BIN), everything else byte for byte identical.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
unit="$here/pam-rt.service"
command -v systemd-analyze >/dev/null 2>&1 || {
    echo "verify.sh: systemd-analyze not found (apt-get install systemd)" >&2; exit 2; }
bin=${PAM_RT_BIN:-$(command -v pam-rt || true)}
[ -n "$bin" ] && [ -x "$bin" ] || {
    echo "verify.sh: no pam-rt executable (install pam_rt or set PAM_RT_BIN)" >&2; exit 2; }
grep -q '^ExecStart=/opt/pam-rt/venv/bin/pam-rt ' "$unit" || {
    echo "verify.sh: ExecStart of $unit is not the expected installed path" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
sed "s#^ExecStart=/opt/pam-rt/venv/bin/pam-rt #ExecStart=$bin #" "$unit" > "$tmp/pam-rt.service"
out=$(SYSTEMD_LOG_COLOR=0 systemd-analyze verify --man=no "$tmp/pam-rt.service" 2>&1) || {
    printf '%s\n' "$out"; echo "verify.sh: systemd-analyze verify failed" >&2; exit 1; }
if [ -n "$out" ]; then
    printf '%s\n' "$out"
    echo "verify.sh: systemd-analyze verify printed the above: treat as failure" >&2
    exit 1
fi
echo "systemd/pam-rt.service: systemd-analyze verify clean"
