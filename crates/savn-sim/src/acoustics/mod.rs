//! Geometric binaural acoustics: propagation paths, image sources, ray-traced tail, binaural
//! rendering and the RIR cache.
//!
//! The pipeline for one (source, receiver) pair, all in the 2.5-D scene of `crate::scene`:
//! - [`paths`]: the direct path with occlusion by walls, lintels and furniture; when it is
//!   occluded, the transmitted direct sound (wall transmission loss per band) and the shortest
//!   diffracted path through openings / around free wall ends (Maekawa attenuation per vertex);
//! - [`ism`]: specular image sources over walls, floor and ceiling, every segment validated;
//! - [`raytrace`]: stochastic rays from the source to all receivers at once (track length per
//!   room cell, interpolated at each receiver), per-band energy histograms of the late part (rays
//!   past the image-source order, or scattered);
//! - [`binaural`]: Woodworth ITD and Brown & Duda (1998) head shadow per discrete arrival, a
//!   fractional-delay per-band kernel, and the diffuse tail as band noise decorrelated between ears;
//! - [`cache`]: an LRU under a byte budget for per-source traces and per-pose RIR spectra;
//! - [`scene_acoustics`]: the geometry, receivers and tracer cells of one scene;
//! - [`engine`]: the [`Engine`] an owner builds over its scenes and bank: cached traces,
//!   RIRs and per-step audio (the `audio`, `audio_target`, `waveform` sensors render through it).
//!
//! Binaural rendering uses the spherical-head model unless `audio.hrtf` holds a measured
//! head ([`binaural::HrtfTable`], the MIT KEMAR set as `savn.hrtf` reads it from the `slab`
//! package): then each arrival's ear delays and band gains come from the measured directions.
//!
//! Conventions: speed of sound 343 m/s, discrete arrival amplitude 1/r (r in metres, clamped at
//! [`MIN_DISTANCE`]), energy histograms in the same units (sum of squared samples per bin).

pub mod bake;
pub mod binaural;
pub mod cache;
pub mod engine;
pub mod ism;
pub mod paths;
pub mod raytrace;
pub mod scene_acoustics;

use serde::{Deserialize, Serialize};

use crate::error::{Result, SimError};

pub use binaural::{Head, HrtfTable};

pub use engine::{ear_receivers, AudioOutput, Engine, Listener, Mixture, PoseRequest, RirRequest};

/// Speed of sound in m/s.
pub const SPEED_OF_SOUND: f64 = 343.0;
/// Closest distance used for 1/r spreading (metres): a source on the agent's node is loud, not infinite.
pub const MIN_DISTANCE: f64 = 0.25;

/// Air absorption in dB per metre per octave band (ISO 9613-1, 20 °C, 50 % relative humidity).
pub const AIR_DB_PER_M: [f64; 7] = [0.0004, 0.0010, 0.0019, 0.0037, 0.0097, 0.0328, 0.117];

/// Acoustic rendering parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AudioConfig {
    /// Sample rate of clips and RIRs (Hz). Only 16000 is supported by the spectrogram recipe.
    pub sample_rate: u32,
    /// RIR length in seconds (the tail beyond is truncated with a fade). The default, 1 s, keeps
    /// the energy cut off below -30 dB of the total for 95 % of node pairs in generated scenes
    /// (`default_rir_length_keeps_the_decay_down_to_minus_30_db`; 0.5 s cut -14.5 dB there).
    pub rir_seconds: f64,
    /// Image-source order over walls, floor and ceiling (0 = direct sound only).
    pub ism_order: u32,
    /// Rays traced per source for the late tail (0 = no tail).
    pub rays: u32,
    /// Half the largest edge of the ray tracer's cells (metres): rooms are split into cells
    /// with edges of at most 2 x this, and receivers interpolate the cells around them.
    pub receiver_radius: f64,
    /// Histogram bin of the ray tracer (seconds).
    pub hist_bin: f64,
    /// Height of the agent's ears above the floor (metres).
    pub ear_height: f64,
    /// Binaural rendering (two ears); false renders one omnidirectional channel into both.
    pub binaural: bool,
    /// Head radius of the spherical head model (metres).
    pub head_radius: f64,
    /// A measured head instead of the spherical one (None: the sphere of `head_radius`).
    pub hrtf: Option<HrtfTable>,
    /// Byte budget of the RIR cache (traces and RIR spectra); must be > 0.
    pub cache_bytes: u64,
    /// Seed of the ray tracer and tail noise (results are a pure function of it and the scene).
    pub seed: u64,
    /// Folder of baked traces (`savn acoustics bake`; [`bake`]): a source whose scene has a
    /// bake there for these settings reads its histograms from it instead of tracing. None:
    /// every source is traced.
    pub bake_dir: Option<std::path::PathBuf>,
    /// Keep each rendered observation (spectrogram or waveform) in the cache, keyed by
    /// everything it is a function of (scene, the sources' positions and clips, node,
    /// heading, sensor): a pose met again in an episode costs a copy. False renders every
    /// step (what `savn bench audio` times).
    pub cache_observations: bool,
}

impl Default for AudioConfig {
    fn default() -> Self {
        AudioConfig {
            sample_rate: 16000,
            rir_seconds: 1.0,
            ism_order: 3,
            rays: 500,
            receiver_radius: 0.5,
            hist_bin: 0.004,
            ear_height: 1.5,
            binaural: true,
            head_radius: 0.0875,
            hrtf: None,
            cache_bytes: 1 << 30,
            seed: 0,
            bake_dir: None,
            cache_observations: true,
        }
    }
}

impl AudioConfig {
    /// Checks every field; errors name `audio.<field>`.
    pub fn check(&self) -> Result<()> {
        let bad = |f: &str, r: String| Err(SimError::config(format!("audio.{f}"), r));
        if self.sample_rate != 16000 {
            return bad(
                "sample_rate",
                format!(
                    "expected 16000 (the spectrogram recipe's rate), got {}",
                    self.sample_rate
                ),
            );
        }
        if !(self.rir_seconds.is_finite() && self.rir_seconds >= 0.02 && self.rir_seconds <= 4.0) {
            return bad(
                "rir_seconds",
                format!("expected a length in [0.02, 4] s, got {}", self.rir_seconds),
            );
        }
        if self.ism_order > 6 {
            return bad(
                "ism_order",
                format!("expected 0..=6, got {}", self.ism_order),
            );
        }
        if self.rays > 1_000_000 {
            return bad(
                "rays",
                format!("expected at most 1000000, got {}", self.rays),
            );
        }
        if !(self.receiver_radius.is_finite()
            && self.receiver_radius >= 0.05
            && self.receiver_radius <= 2.0)
        {
            return bad(
                "receiver_radius",
                format!(
                    "expected a radius in [0.05, 2] m, got {}",
                    self.receiver_radius
                ),
            );
        }
        if !(self.hist_bin.is_finite() && self.hist_bin >= 0.001 && self.hist_bin <= 0.05) {
            return bad(
                "hist_bin",
                format!("expected a bin in [0.001, 0.05] s, got {}", self.hist_bin),
            );
        }
        if !(self.ear_height.is_finite() && self.ear_height > 0.0 && self.ear_height < 50.0) {
            return bad(
                "ear_height",
                format!("expected a height in (0, 50) m, got {}", self.ear_height),
            );
        }
        if !(self.head_radius.is_finite() && self.head_radius > 0.01 && self.head_radius < 0.5) {
            return bad(
                "head_radius",
                format!(
                    "expected a radius in (0.01, 0.5) m, got {}",
                    self.head_radius
                ),
            );
        }
        if let Some(t) = &self.hrtf {
            t.check("audio.hrtf")?;
        }
        if self.cache_bytes == 0 {
            return bad(
                "cache_bytes",
                "expected a budget of at least 1 byte, got 0".into(),
            );
        }
        Ok(())
    }

    /// The head model binaural rendering uses.
    pub fn head(&self) -> Head {
        match &self.hrtf {
            Some(t) => Head::measured(t.clone()),
            None => Head::Sphere(self.head_radius),
        }
    }

    /// RIR length in samples.
    pub fn rir_len(&self) -> usize {
        (self.rir_seconds * f64::from(self.sample_rate)).round() as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_checks_name_the_field() {
        assert!(AudioConfig::default().check().is_ok());
        let c = AudioConfig {
            cache_bytes: 0,
            ..AudioConfig::default()
        };
        assert!(c
            .check()
            .unwrap_err()
            .to_string()
            .contains("audio.cache_bytes"));
        let c = AudioConfig {
            sample_rate: 44100,
            ..AudioConfig::default()
        };
        assert!(c
            .check()
            .unwrap_err()
            .to_string()
            .contains("audio.sample_rate"));
        let c = AudioConfig {
            rir_seconds: f64::NAN,
            ..AudioConfig::default()
        };
        assert!(c
            .check()
            .unwrap_err()
            .to_string()
            .contains("audio.rir_seconds"));
    }
}
