//! The `rgb`, `depth` and `semantic` sensors: views of the frame their group renders once per
//! env and step (through its one [`SceneViews`]).

use std::any::Any;
use std::sync::Arc;

use crate::error::{Result, SimError};
use crate::vision::{Frame, SceneViews, SEMANTIC_CLASSES};

use super::{DType, Sensor, SensorContext, SensorOut, SensorSpec};

/// Which image a [`VisionSensor`] returns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VisionKind {
    /// uint8 [H, W, 3].
    Rgb,
    /// float32 [H, W, 1], planar metres clipped to [min, max] (normalised to [0, 1] if set).
    Depth,
    /// uint8 [H, W], ids of [`SEMANTIC_CLASSES`].
    Semantic,
}

impl VisionKind {
    /// `rgb`, `depth` or `semantic`.
    pub fn parse(name: &str) -> Option<VisionKind> {
        match name {
            "rgb" => Some(VisionKind::Rgb),
            "depth" => Some(VisionKind::Depth),
            "semantic" => Some(VisionKind::Semantic),
            _ => None,
        }
    }
}

/// The `rgb`, `depth` or `semantic` sensor.
pub struct VisionSensor {
    spec: SensorSpec,
    kind: VisionKind,
    views: Arc<SceneViews>,
}

impl VisionSensor {
    pub fn new(kind: VisionKind, views: Arc<SceneViews>) -> VisionSensor {
        let cfg = views.config();
        let (h, w) = (cfg.height, cfg.width);
        let spec = match kind {
            VisionKind::Rgb => SensorSpec {
                name: "rgb".into(),
                shape: vec![h, w, 3],
                dtype: DType::U8,
                low: 0.0,
                high: 255.0,
            },
            VisionKind::Depth => SensorSpec {
                name: "depth".into(),
                shape: vec![h, w, 1],
                dtype: DType::F32,
                low: if cfg.normalize_depth {
                    0.0
                } else {
                    cfg.min_depth as f32
                },
                high: if cfg.normalize_depth {
                    1.0
                } else {
                    cfg.max_depth as f32
                },
            },
            VisionKind::Semantic => SensorSpec {
                name: "semantic".into(),
                shape: vec![h, w],
                dtype: DType::U8,
                low: 0.0,
                high: (SEMANTIC_CLASSES.len() - 1) as f32,
            },
        };
        VisionSensor { spec, kind, views }
    }
}

impl Sensor for VisionSensor {
    fn spec(&self) -> &SensorSpec {
        &self.spec
    }

    fn observe(
        &self,
        _ctx: &SensorContext<'_>,
        frame: Option<&Frame>,
        _scratch: &mut (dyn Any + Send),
        out: SensorOut<'_>,
    ) -> Result<()> {
        let Some(fr) = frame else {
            return Err(SimError::Internal(format!(
                "sensor `{}` observed without its group's frame",
                self.spec.name
            )));
        };
        let n = self.spec.len();
        match (self.kind, out) {
            (VisionKind::Rgb, SensorOut::U8(o)) if o.len() == n => o.copy_from_slice(&fr.rgb),
            (VisionKind::Semantic, SensorOut::U8(o)) if o.len() == n => {
                o.copy_from_slice(&fr.semantic)
            }
            (VisionKind::Depth, SensorOut::F32(o)) if o.len() == n => {
                let cfg = self.views.config();
                for (o, &d) in o.iter_mut().zip(&fr.depth) {
                    *o = cfg.map_depth(d);
                }
            }
            _ => {
                return Err(SimError::Internal(format!(
                    "sensor `{}` got a buffer of the wrong type or length",
                    self.spec.name
                )))
            }
        }
        Ok(())
    }
}
