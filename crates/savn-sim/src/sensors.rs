//! The sensor registry. A sensor turns one environment's state into one fixed-shape array per
//! step; the batch allocates one `[N, ...shape]` buffer per sensor and each env writes its row.
//! New sensors are added here (one `build_sensor` arm) without touching the env loop.

use std::any::Any;
use std::sync::Arc;

use crate::config::EnvConfig;
use crate::episode::Episode;
use crate::error::{Result, SimError};
use crate::nav::{heading_angle, NavGraph, Pose};
use crate::scene::Scene;

/// Element type of a sensor's array.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DType {
    F32,
    U8,
}

/// Name, shape (per env) and value range of a sensor.
#[derive(Clone, Debug, PartialEq)]
pub struct SensorSpec {
    pub name: String,
    pub shape: Vec<usize>,
    pub dtype: DType,
    pub low: f32,
    pub high: f32,
}

impl SensorSpec {
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One env's row of a sensor buffer.
pub enum SensorOut<'a> {
    F32(&'a mut [f32]),
    U8(&'a mut [u8]),
}

/// A scene of the batch with everything derived from it.
#[derive(Debug)]
pub struct SceneEntry {
    pub scene: Scene,
    pub graph: NavGraph,
}

/// Sound clips handed in by Python: `clips` is [num_clips * clip_len] float32 at 16 kHz.
#[derive(Clone, Debug, Default)]
pub struct ClipBank {
    pub clips: Vec<f32>,
    pub clip_len: usize,
    pub class_of_clip: Vec<u32>,
    pub num_classes: usize,
    pub sample_rate: u32,
}

impl ClipBank {
    pub fn num_clips(&self) -> usize {
        self.class_of_clip.len()
    }
    pub fn clip(&self, id: u32) -> &[f32] {
        let s = id as usize * self.clip_len;
        &self.clips[s..s + self.clip_len]
    }
    pub fn validate(&self) -> Result<()> {
        if self.clip_len == 0 || self.clips.len() != self.clip_len * self.class_of_clip.len() {
            return Err(SimError::audio(
                "clips",
                format!(
                    "expected [{} clips, clip_len] samples, got {} values with clip_len {}",
                    self.class_of_clip.len(),
                    self.clips.len(),
                    self.clip_len
                ),
            ));
        }
        if let Some(i) = self.clips.iter().position(|v| !v.is_finite()) {
            return Err(SimError::audio(
                "clips",
                format!(
                    "expected finite samples, got {} in clip {}",
                    self.clips[i],
                    i / self.clip_len
                ),
            ));
        }
        if let Some(&c) = self
            .class_of_clip
            .iter()
            .find(|&&c| c as usize >= self.num_classes)
        {
            return Err(SimError::audio(
                "class_of_clip",
                format!("expected class ids < {} classes, got {c}", self.num_classes),
            ));
        }
        Ok(())
    }
}

/// Shared, read-only inputs of all sensors of a batch.
#[derive(Debug)]
pub struct Resources {
    pub scenes: Vec<Arc<SceneEntry>>,
    pub bank: Arc<ClipBank>,
}

/// What a sensor may read of one env at one step.
pub struct SensorContext<'a> {
    /// Index of the scene in [`Resources::scenes`] (a cache key).
    pub scene_index: usize,
    pub scene: &'a SceneEntry,
    pub episode: &'a Episode,
    pub pose: Pose,
    pub step: u32,
}

impl SensorContext<'_> {
    /// Agent position (x, y) on its node.
    pub fn position(&self) -> [f64; 2] {
        self.scene.graph.position(self.pose.node)
    }
    /// Heading angle in radians (0 faces +y).
    pub fn heading_rad(&self) -> f64 {
        heading_angle(self.pose.heading)
    }
}

/// A sensor: pure in its context (same context -> same output, whatever the thread), so
/// batches are deterministic for any thread count.
pub trait Sensor: Send + Sync {
    fn spec(&self) -> &SensorSpec;
    /// Per-env scratch (buffers reused every step). Called once per env.
    fn new_scratch(&self) -> Box<dyn Any + Send> {
        Box::new(())
    }
    /// Writes this env's observation into `out` (length `spec().len()`).
    fn observe(
        &self,
        ctx: &SensorContext<'_>,
        scratch: &mut (dyn Any + Send),
        out: SensorOut<'_>,
    ) -> Result<()>;
}

/// `pose`: [x, y, heading_rad, step] as float32 (a debugging / privileged sensor).
pub struct PoseSensor {
    spec: SensorSpec,
}

impl PoseSensor {
    pub fn new() -> Self {
        PoseSensor {
            spec: SensorSpec {
                name: "pose".into(),
                shape: vec![4],
                dtype: DType::F32,
                low: -1e6,
                high: 1e6,
            },
        }
    }
}

impl Default for PoseSensor {
    fn default() -> Self {
        Self::new()
    }
}

impl Sensor for PoseSensor {
    fn spec(&self) -> &SensorSpec {
        &self.spec
    }
    fn observe(
        &self,
        ctx: &SensorContext<'_>,
        _scratch: &mut (dyn Any + Send),
        out: SensorOut<'_>,
    ) -> Result<()> {
        let SensorOut::F32(o) = out else {
            return Err(SimError::Internal(
                "pose sensor expects an f32 buffer".into(),
            ));
        };
        let p = ctx.position();
        o.copy_from_slice(&[
            p[0] as f32,
            p[1] as f32,
            ctx.heading_rad() as f32,
            ctx.step as f32,
        ]);
        Ok(())
    }
}

/// Names of all registered sensors.
pub const SENSOR_NAMES: &[&str] = &[
    "pose",
    "rgb",
    "depth",
    "semantic",
    "audio",
    "audio_target",
    "waveform",
];

/// Builds the sensor called `name`.
pub fn build_sensor(name: &str, cfg: &EnvConfig, res: &Resources) -> Result<Box<dyn Sensor>> {
    match name {
        "pose" => Ok(Box::new(PoseSensor::new())),
        "rgb" | "depth" | "semantic" => crate::vision::sensor::build(name, &cfg.vision, res),
        "audio" | "audio_target" | "waveform" => {
            crate::acoustics::sensor::build(name, &cfg.audio, res)
        }
        other => Err(SimError::config(
            "sensors",
            format!(
                "unknown sensor `{other}`; expected one of: {}",
                SENSOR_NAMES.join(", ")
            ),
        )),
    }
}
