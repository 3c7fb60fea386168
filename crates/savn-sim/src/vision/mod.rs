//! Egocentric RGB-D rendering from the 2.5-D scene.

use serde::{Deserialize, Serialize};

/// Camera parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisionConfig {
    pub width: usize,
    pub height: usize,
    /// Horizontal field of view in degrees.
    pub hfov_deg: f64,
    /// Camera height above the floor in metres.
    pub camera_height: f64,
    /// Depth clipping range in metres.
    pub min_depth: f64,
    pub max_depth: f64,
    /// Map depth to [0, 1] over [min_depth, max_depth].
    pub normalize_depth: bool,
}

impl Default for VisionConfig {
    fn default() -> Self {
        VisionConfig {
            width: 64,
            height: 64,
            hfov_deg: 90.0,
            camera_height: 1.5,
            min_depth: 0.0,
            max_depth: 10.0,
            normalize_depth: true,
        }
    }
}
