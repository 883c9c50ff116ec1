# Sourced by cluster/start-head.sh and start-node.sh: `ray_start TEMP [ray start flags]` runs
# `ray start --temp-dir TEMP …` in a session of its own, its output kept in TEMP.start.log. Ray
# gives a new raylet a fixed 30 s to register with its GCS (`ray/_private/node.py`), which a
# loaded machine can miss; `ray start` then exits with "timed out during startup" and leaves what
# it started running. On that message alone, this kills every process naming TEMP and starts once
# more.
ray_start() {
  local temp="$1" log="$1.start.log" attempt
  shift
  for attempt in 1 2; do
    # a file, not a pipe: the services `ray start` leaves running may hold its output open
    if setsid --wait ray start --temp-dir "$temp" "$@" < /dev/null > "$log" 2>&1; then
      cat "$log"
      return 0
    fi
    cat "$log" >&2
    if [ "$attempt" = 2 ] || ! grep -q "timed out during startup" "$log"; then
      return 1
    fi
    pkill -KILL -f -- "$temp/" 2>/dev/null || true
    echo "$(basename "$0"): the raylet missed Ray's 30 s to register; starting once more" >&2
  done
}
