#!/usr/bin/env bash
# The public types of corridor, corridor-arm, corridor-executor and corridor-ipc carry compiled
# examples, which `cargo test --workspace` runs with the rest. A crate whose doc tests are gone
# would pass that in silence: `doctest = false` in its Cargo.toml or a proc-macro lib makes
# `cargo test` skip them (while `cargo test --doc` still runs them), and examples rewritten as
# text blocks are no tests at all. So check both here.
#
#   bash scripts/check_doctests.sh        (CARGO=... to use another cargo)
set -euo pipefail

CARGO="${CARGO:-cargo}"
CRATES=(corridor corridor-arm corridor-executor corridor-ipc)
MIN=3
status=0

# What `cargo test` does with each library's doc tests.
"$CARGO" metadata --format-version 1 --no-deps | python3 -c '
import json, sys
want = set(sys.argv[1:])
bad = 0
for p in json.load(sys.stdin)["packages"]:
    name = p["name"]
    if name not in want:
        continue
    want.discard(name)
    libs = [t for t in p["targets"] if "lib" in t["kind"]]
    if not libs or not libs[0].get("doctest", False):
        print(f"[doctests] cargo test skips the doc tests of {name} (doctest = false, or no plain lib target)", file=sys.stderr)
        bad = 1
for name in sorted(want):
    print(f"[doctests] no package {name} in the workspace", file=sys.stderr)
    bad = 1
sys.exit(bad)
' "${CRATES[@]}" || status=1

for crate in "${CRATES[@]}"; do
  # `--list` names the doc tests without compiling them.
  listing="$("$CARGO" test -q --doc -p "$crate" -- --list)"
  n="$(grep -c ': test$' <<<"$listing" || true)"
  if [ "$n" -lt "$MIN" ]; then
    echo "[doctests] $crate has $n doc tests, expected at least $MIN (compiled examples on its main public types)" >&2
    status=1
  else
    echo "[doctests] $crate: $n"
  fi
done
exit "$status"
