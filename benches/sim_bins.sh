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
