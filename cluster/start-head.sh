#!/usr/bin/env bash
# Start a Ray head on this machine, bound to 127.0.0.1, with Ray's token authentication on.
#   cluster/start-head.sh            # 2 CPUs, GCS :6379, dashboard/jobs :8265
#   NUM_CPUS=8 RAY_PORT=6380 DASHBOARD_PORT=8266 cluster/start-head.sh [more `ray start` flags]
#   NODE_IP=auto NUM_CPUS= DASHBOARD_HOST=0.0.0.0 cluster/start-head.sh   # a head other machines
#     join (cluster/start-node.sh): Ray picks this machine's address and counts its CPUs
# Then, in any shell that submits or fetches:  source ~/.uavbs-cluster/client.env
# The head runs in its own process group with its own temp dir, so cluster/stop-head.sh stops it
# and nothing else.
set -euo pipefail
dir="${UAVBS_CLUSTER_DIR:-$HOME/.uavbs-cluster}"
mkdir -p "$dir" && chmod 700 "$dir"
token="$dir/auth_token"
if [ ! -s "$token" ]; then  # 256 random bits, the format `ray` itself generates
  (umask 077 && python3 -c 'import secrets; print(secrets.token_hex(32))' > "$token")
fi
if [ -s "$dir/head.pgid" ] && kill -0 -- "-$(cat "$dir/head.pgid")" 2>/dev/null; then
  echo "error: a head started from $dir is still running (process group $(cat "$dir/head.pgid")); cluster/stop-head.sh first" >&2
  exit 2
fi
temp="$dir/ray"  # short: Ray's unix sockets live below it
export RAY_AUTH_MODE=token RAY_AUTH_TOKEN_PATH="$token"
where=(--node-ip-address "${NODE_IP:-127.0.0.1}")
[ "${NODE_IP:-}" = auto ] && where=()
cpus=(--num-cpus "${NUM_CPUS-2}")
[ -z "${NUM_CPUS-2}" ] && cpus=()
# shellcheck source=cluster/ray-start.sh
. "$(dirname "$0")/ray-start.sh"
ray_start "$temp" --head "${where[@]}" --port "${RAY_PORT:-6379}" "${cpus[@]}" \
  --dashboard-host "${DASHBOARD_HOST:-127.0.0.1}" --dashboard-port "${DASHBOARD_PORT:-8265}" \
  --disable-usage-stats "$@"
gcs=$(pgrep -f -- "gcs_server --log_dir=$temp/" | head -n 1)
ps -o pgid= -p "$gcs" | tr -d ' ' > "$dir/head.pgid"
cat > "$dir/client.env" <<ENV
# source this file before \`uavbs submit | status | logs | stop\` (and \`uavbs train\` on the cluster)
export RAY_AUTH_MODE=token
export RAY_AUTH_TOKEN_PATH="$token"
export RAY_JOBS_ADDRESS="http://127.0.0.1:${DASHBOARD_PORT:-8265}"
export RAY_ADDRESS="127.0.0.1:${RAY_PORT:-6379}"
ENV
echo "head started (process group $(cat "$dir/head.pgid")); client settings in $dir/client.env"
