#!/usr/bin/env bash
# Stop the node that cluster/start-node.sh started from this UAVBS_CLUSTER_DIR, and only it.
exec bash "$(dirname "$0")/stop-head.sh" --node
