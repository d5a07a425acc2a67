#!/usr/bin/env bash
# Prints every third-party crate that `make test` (the workspace without the viz) would
# compile with other features than `make test-viz` (the whole workspace), and exits 1 if
# there is any: `make test-viz` would then compile that crate, and all above it, a second
# time. Add such a crate to workspace-hack/Cargo.toml with the features printed here.
# Needs the nightly toolchain for `cargo build --unit-graph` (nothing is built).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
. scripts/env.sh
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
graph() { cargo +nightly build --quiet --unit-graph -Z unstable-options --profile test --workspace --all-targets "$@"; }
graph > "$work/all.json"
graph --exclude shapeservo-viz > "$work/some.json"
python3 - "$work/all.json" "$work/some.json" <<'PY'
import json, sys

def units(path):
    """(package, mode, target) -> the sorted feature sets of its units, third-party crates only."""
    out = {}
    for u in json.load(open(path))["units"]:
        if u["pkg_id"].startswith("path+file"):
            continue
        key = (u["pkg_id"].split("#")[-1], u["mode"], u["target"]["name"])
        out.setdefault(key, []).append(tuple(sorted(u["features"])))
    return {k: sorted(v) for k, v in out.items()}

every, some = units(sys.argv[1]), units(sys.argv[2])
differ = sorted(k for k in some if k in every and every[k] != some[k])
for package, mode, target in differ:
    wanted = sorted(set().union(*map(set, every[(package, mode, target)])))
    print(f"{package} ({mode} {target}): the whole workspace builds it with {wanted}, "
          f"the workspace without the viz with {[list(f) for f in some[(package, mode, target)]]}")
sys.exit(1 if differ else 0)
PY
