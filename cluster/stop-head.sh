#!/usr/bin/env bash
# Stop the Ray processes of this machine (the head started by start-head.sh and its workers).
set -euo pipefail
ray stop
