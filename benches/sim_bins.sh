# Sourced by the simulator benchmarks: the binaries to run. RAIDSTORE_BIN and
# RAIDSTORE_EXAMPLES pick them; by default the simulator's venv is set up and
# release builds of the binary and raid-sim's examples are made and used.
if [ -z "${RAIDSTORE_BIN:-}" ]; then
  make -s setup-sim
  cargo build --release -q --bins
  cargo build --release -q -p raid-sim --examples
  RAIDSTORE_BIN=target/release/raidstore
  RAIDSTORE_EXAMPLES=target/release/examples
fi
EX=${RAIDSTORE_EXAMPLES:-target/release/examples}

# evaluate_into DIR NAME ARGS...: `raidstore eval ARGS --json` into DIR/NAME.json,
# unless that is already there (resumable benches). The report lands under a
# .part name first, so an interrupted eval leaves nothing that looks finished.
evaluate_into() {
  local dir=$1 name=$2; shift 2
  [ -s "$dir/$name.json" ] && return
  $RAIDSTORE_BIN --store "$STORE" eval "$@" --json > "$dir/$name.json.part"
  mv "$dir/$name.json.part" "$dir/$name.json"
  echo "$name done"
}
