//! Applications on the world model (the baton handover; later multilateration and replay),
//! their metrics and the Rerun recording.

mod handover;

pub use handover::run_handover;
