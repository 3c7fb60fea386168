//! Egocentric RGB-D rendering from the 2.5-D scene.
//!
//! The scene is a floor plan of vertical panels (walls, door lintels, furniture faces) plus
//! horizontal planes (floor, ceiling, furniture tops), so the renderer is a column caster:
//! every panel is projected once per frame onto the image columns it spans (1/z is linear in
//! screen x, so each column's hit is solved exactly), each column's hits are sorted front to
//! back and fill the still-empty rows of the column; what stays empty is floor (below the
//! horizon) or ceiling (above). Depth is planar (distance along the view axis), the projection
//! is a pinhole with square pixels, so straight edges stay straight.
//!
//! - [`VisionConfig`]: camera and depth parameters (checked by [`VisionConfig::check`]).
//! - [`VisionScene`]: a scene prepared for rendering (panels, boxes, rooms, surface styles).
//! - [`Renderer`]: per-resolution tables and [`Renderer::render`] into a [`FrameMut`].
//! - [`SceneViews`]: one renderer over a batch's prepared scenes; [`render_many`]: many
//!   frames of one scene in parallel. The `rgb`, `depth` and `semantic` sensors
//!   (`crate::sensors`) share one render per env and step.

mod render;
mod scene;
mod texture;
mod views;

use serde::{Deserialize, Serialize};

use crate::error::{Result, SimError};

pub use render::{Camera, Frame, FrameMut, RenderScratch, Renderer};
pub use scene::{semantic_class, VisionScene, SEMANTIC_CLASSES};
pub use views::{render_many, SceneViews};

/// Largest accepted image side in pixels.
pub const MAX_RESOLUTION: usize = 4096;

/// Camera parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisionConfig {
    pub width: usize,
    pub height: usize,
    /// Horizontal field of view in degrees, in (0, 180). The vertical one follows from the
    /// aspect ratio (square pixels).
    pub hfov_deg: f64,
    /// Camera height above the floor in metres (below every scene's ceiling).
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

impl VisionConfig {
    /// Checks ranges; errors name the field and what was expected.
    pub fn check(&self) -> Result<()> {
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if v == 0 || v > MAX_RESOLUTION {
                return Err(SimError::vision(
                    field,
                    format!("expected a resolution in 1..={MAX_RESOLUTION} pixels, got {v}"),
                ));
            }
        }
        if !(self.hfov_deg.is_finite() && self.hfov_deg > 0.0 && self.hfov_deg < 180.0) {
            return Err(SimError::vision(
                "hfov_deg",
                format!(
                    "expected a field of view in (0, 180) degrees, got {}",
                    self.hfov_deg
                ),
            ));
        }
        if !(self.camera_height.is_finite() && self.camera_height > 0.0) {
            return Err(SimError::vision(
                "camera_height",
                format!(
                    "expected a height above the floor (> 0 m), got {}",
                    self.camera_height
                ),
            ));
        }
        if !(self.min_depth.is_finite() && self.min_depth >= 0.0) {
            return Err(SimError::vision(
                "min_depth",
                format!("expected a finite depth >= 0 m, got {}", self.min_depth),
            ));
        }
        if !(self.max_depth.is_finite() && self.max_depth > self.min_depth) {
            return Err(SimError::vision(
                "max_depth",
                format!(
                    "expected a finite depth > min_depth = {} m, got {}",
                    self.min_depth, self.max_depth
                ),
            ));
        }
        Ok(())
    }

    /// Checks that the camera fits under the scene's ceiling.
    pub fn check_scene(&self, scene: &crate::scene::Scene) -> Result<()> {
        check_camera_height(self.camera_height, scene)
    }

    /// Maps a planar depth in metres to the configured output (clipped, maybe normalised).
    #[inline]
    pub fn map_depth(&self, d: f32) -> f32 {
        let (lo, hi) = (self.min_depth as f32, self.max_depth as f32);
        let c = d.clamp(lo, hi);
        if self.normalize_depth {
            (c - lo) / (hi - lo)
        } else {
            c
        }
    }
}

/// A camera at `z` metres must be strictly between the floor and the ceiling of `scene`.
pub(crate) fn check_camera_height(z: f64, scene: &crate::scene::Scene) -> Result<()> {
    if !(z.is_finite() && z > 0.0 && z < scene.ceiling_height) {
        return Err(SimError::vision(
            "camera_height",
            format!(
                "expected a camera between the floor and the ceiling of scene `{}` \
                 (0 < z < {} m), got {z} m",
                scene.id, scene.ceiling_height
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_errors_name_the_field() {
        let ok = VisionConfig::default();
        assert!(ok.check().is_ok());
        let cases: Vec<(VisionConfig, &str)> = vec![
            (
                VisionConfig {
                    width: 0,
                    ..ok.clone()
                },
                "width",
            ),
            (
                VisionConfig {
                    height: 0,
                    ..ok.clone()
                },
                "height",
            ),
            (
                VisionConfig {
                    hfov_deg: 0.0,
                    ..ok.clone()
                },
                "hfov_deg",
            ),
            (
                VisionConfig {
                    hfov_deg: 180.0,
                    ..ok.clone()
                },
                "hfov_deg",
            ),
            (
                VisionConfig {
                    hfov_deg: f64::NAN,
                    ..ok.clone()
                },
                "hfov_deg",
            ),
            (
                VisionConfig {
                    camera_height: -1.0,
                    ..ok.clone()
                },
                "camera_height",
            ),
            (
                VisionConfig {
                    max_depth: 0.0,
                    ..ok.clone()
                },
                "max_depth",
            ),
            (
                VisionConfig {
                    min_depth: -0.1,
                    ..ok.clone()
                },
                "min_depth",
            ),
        ];
        for (cfg, field) in cases {
            match cfg.check() {
                Err(SimError::Vision { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: expected a vision error, got {other:?}"),
            }
        }
        let scene = crate::scene::Scene::shoebox(4.0, 4.0, 2.5, 0.2, 0.0).unwrap();
        assert!(ok.check_scene(&scene).is_ok());
        let high = VisionConfig {
            camera_height: 2.6,
            ..ok.clone()
        };
        assert!(matches!(
            high.check_scene(&scene),
            Err(SimError::Vision { .. })
        ));
    }

    #[test]
    fn depth_mapping_clips_and_normalises() {
        let c = VisionConfig {
            min_depth: 1.0,
            max_depth: 5.0,
            ..Default::default()
        };
        assert_eq!(c.map_depth(0.5), 0.0);
        assert_eq!(c.map_depth(3.0), 0.5);
        assert_eq!(c.map_depth(f32::INFINITY), 1.0);
        let raw = VisionConfig {
            normalize_depth: false,
            ..c
        };
        assert_eq!(raw.map_depth(3.0), 3.0);
        assert_eq!(raw.map_depth(9.0), 5.0);
    }
}
