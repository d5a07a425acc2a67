#!/usr/bin/env bash
# Writes Zenoh logins for every shapeservo role: the router's dictionary (users.txt,
# `user:password` lines, for deploy/zenoh/router-acl.json5) and one env file per role
# (ROLE.env, sourced before starting that node) with SHAPESERVO_ZENOH_USER and
# SHAPESERVO_ZENOH_PASSWORD. Passwords are 32 random hex digits.
#
#   deploy/security/make-credentials.sh [DIR]     (default: deploy/security)
#
# Copy users.txt to the router's machine only, and each ROLE.env to the machine that runs
# that role. Existing files are not overwritten.
set -euo pipefail
dir="${1:-$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)}"
mkdir -p "$dir"
umask 077
if [ -e "$dir/users.txt" ]; then
  echo "$dir/users.txt exists; remove it first to make new logins" >&2
  exit 1
fi
for role in camera robot planner predictor operator viewer; do
  password="$(od -An -N16 -tx1 /dev/urandom | tr -d ' \n')"
  echo "$role:$password" >> "$dir/users.txt"
  printf 'export SHAPESERVO_ZENOH_USER=%s\nexport SHAPESERVO_ZENOH_PASSWORD=%s\n' "$role" "$password" > "$dir/$role.env"
done
echo "wrote $dir/users.txt and $dir/{camera,robot,planner,predictor,operator,viewer}.env"
