#!/usr/bin/env bash
# Stop the head that cluster/start-head.sh started from this UAVBS_CLUSTER_DIR, and only it: its
# process group, then any straggler that names its temp dir; with --node, the node that
# cluster/start-node.sh started (cluster/stop-node.sh). Other Ray processes on the machine
# (an embedded `uavbs train`, another head) keep running; `ray stop` stops all of this user's.
set -euo pipefail
dir="${UAVBS_CLUSTER_DIR:-$HOME/.uavbs-cluster}"
role=head temp="$dir/ray"
if [ "${1:-}" = --node ]; then
  role=node temp="$dir/node-ray"
fi
if [ ! -s "$dir/$role.pgid" ]; then
  echo "error: no $role recorded in $dir/$role.pgid (started by cluster/start-$role.sh?)" >&2
  exit 2
fi
pgid=$(cat "$dir/$role.pgid")
kill -TERM -- "-$pgid" 2>/dev/null || true
for _ in $(seq 1 40); do  # Ray's services take a few seconds to exit on SIGTERM
  kill -0 -- "-$pgid" 2>/dev/null || break
  sleep 0.5
done
kill -KILL -- "-$pgid" 2>/dev/null || true
pkill -KILL -f -- "$temp/" 2>/dev/null || true
rm -f "$dir/$role.pgid"
echo "$role stopped (process group $pgid)"
