//! Controllers whose whole per-sample step runs in Rust, for the hot closed loop.

mod regulation;

pub use regulation::{OffsetFreeRegulator, RegulatorDesign, SolveStats};
