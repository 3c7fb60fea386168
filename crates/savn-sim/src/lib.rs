//! savn-sim: the core of savn, a simulator for Semantic AudioGoal navigation.
//!
//! Pure Rust; the PyO3 bindings live in `python/`, compiled only with the `python` feature, and
//! only convert: every check and computation is a core function.
//! Units: metres, seconds, hertz, radians. World frame: x east, y north, z up, floor at z = 0.

pub mod acoustics;
pub mod batch;
pub mod config;
pub mod dsp;
pub mod env;
pub mod episode;
pub mod error;
pub mod nav;
pub mod resources;
pub mod scene;
pub mod sensors;
pub mod util;
pub mod vision;

#[cfg(feature = "python")]
mod python;

pub use config::EnvConfig;
pub use error::{Result, SimError};
