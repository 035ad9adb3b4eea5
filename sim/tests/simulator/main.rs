//! raid-sim's library-level tests, as one test binary (the stack is linked once,
//! not once per file): the bridge against the point-mass worker, and the expert,
//! closed-loop evaluation and GRPO in the real LIBERO simulator.

mod bridge;
mod eval;
mod grpo;
mod libero_expert;
mod render_modes;
mod worker_exception;
