#!/usr/bin/env bash
# After `make test`: every process still in the test run's session (SID given) was left behind by a
# test. Each is reported, then ended; their presence fails the run.
set -u
sid="$1"
left=$(ps -eo sid=,pid=,args= | awk -v sid="$sid" '$1 == sid { $1 = ""; print }')
if [ -n "$left" ]; then
    echo "processes left behind by the tests (now killed):"
    echo "$left" | sed 's/^/  /'
    echo "$left" | awk '{ print $1 }' | xargs -r kill -9
    exit 1
fi
echo "no process left behind by the tests"
