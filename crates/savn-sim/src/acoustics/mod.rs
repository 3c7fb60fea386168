//! Geometric binaural acoustics: propagation paths, image sources, ray-traced tail, binaural
//! rendering and the RIR cache.

use serde::{Deserialize, Serialize};

/// Acoustic rendering parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AudioConfig {
    /// Sample rate of clips and RIRs (Hz).
    pub sample_rate: u32,
    /// RIR length in seconds.
    pub rir_seconds: f64,
}

impl Default for AudioConfig {
    fn default() -> Self {
        AudioConfig {
            sample_rate: 16000,
            rir_seconds: 0.5,
        }
    }
}
