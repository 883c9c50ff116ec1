#!/usr/bin/env bash
# Join this machine to a head started by cluster/start-head.sh, with the head's token.
#   RAY_HEAD_IP=10.0.0.10 cluster/start-node.sh       # this machine's CPUs, the head's GCS :6379
#   RAY_HEAD_IP=… RAY_PORT=6380 NUM_CPUS=4 NODE_IP=… cluster/start-node.sh [more `ray start` flags]
# The head's token must be in $UAVBS_CLUSTER_DIR/auth_token first (copy the head's file there).
# The node runs in its own process group with its own temp dir; cluster/stop-node.sh stops it
# and nothing else.
set -euo pipefail
dir="${UAVBS_CLUSTER_DIR:-$HOME/.uavbs-cluster}"
token="$dir/auth_token"
if [ ! -s "$token" ]; then
  echo "error: no token in $token: copy the head's auth_token there first" >&2
  exit 2
fi
if [ -z "${RAY_HEAD_IP:-}" ]; then
  echo "error: RAY_HEAD_IP is not set: the head's address (the cluster launcher sets it)" >&2
  exit 2
fi
if [ -s "$dir/node.pgid" ] && kill -0 -- "-$(cat "$dir/node.pgid")" 2>/dev/null; then
  echo "error: a node started from $dir is still running (process group $(cat "$dir/node.pgid")); cluster/stop-node.sh first" >&2
  exit 2
fi
temp="$dir/node-ray"  # short: Ray's unix sockets live below it
export RAY_AUTH_MODE=token RAY_AUTH_TOKEN_PATH="$token"
where=()  # Ray picks the address that reaches the head, unless told
[ -n "${NODE_IP:-}" ] && where=(--node-ip-address "$NODE_IP")
cpus=()
[ -n "${NUM_CPUS:-}" ] && cpus=(--num-cpus "$NUM_CPUS")
# shellcheck source=cluster/ray-start.sh
. "$(dirname "$0")/ray-start.sh"
ray_start "$temp" --address "$RAY_HEAD_IP:${RAY_PORT:-6379}" "${where[@]}" "${cpus[@]}" \
  --disable-usage-stats "$@"
raylet=$(pgrep -f -- "raylet --raylet_socket_name=$temp/" | head -n 1)
ps -o pgid= -p "$raylet" | tr -d ' ' > "$dir/node.pgid"
echo "node joined $RAY_HEAD_IP:${RAY_PORT:-6379} (process group $(cat "$dir/node.pgid"))"
