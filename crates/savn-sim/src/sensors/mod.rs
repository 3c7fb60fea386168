//! Sensors. A sensor turns one environment's state into one fixed-shape array per step; the
//! batch allocates one `[N, ...shape]` buffer per sensor and each env writes its row.
//!
//! A batch builds one [`SensorGroup`] from its config: the group owns what its sensors share
//! (the acoustic [`Engine`] of the audio sensors, the [`SceneViews`] renderer of the vision
//! sensors) and hands it to them; it renders each env's frame once per step for all vision
//! sensors. Two groups share nothing. New sensors are added here (one arm of
//! [`SensorGroup::new`]) without touching the env loop.
//!
//! Module graph: `batch -> sensors -> {acoustics, vision} -> resources`; neither acoustics
//! nor vision knows of sensors.

mod audio;
mod pose;
mod vision;

use std::any::Any;
use std::sync::Arc;

use crate::acoustics::{AudioOutput, Engine};
use crate::config::EnvConfig;
use crate::episode::Episode;
use crate::error::{Result, SimError};
use crate::nav::{heading_angle, Pose};
use crate::resources::{Resources, SceneEntry};
use crate::vision::{Frame, RenderScratch, SceneViews};

pub use audio::AudioSensor;
pub use pose::PoseSensor;
pub use vision::{VisionKind, VisionSensor};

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
    /// Writes this env's observation into `out` (length `spec().len()`). `frame` is the env's
    /// view this step when the group has vision sensors.
    fn observe(
        &self,
        ctx: &SensorContext<'_>,
        frame: Option<&Frame>,
        scratch: &mut (dyn Any + Send),
        out: SensorOut<'_>,
    ) -> Result<()>;
}

/// Names of all sensors [`SensorGroup::new`] can build.
pub const SENSOR_NAMES: &[&str] = &[
    "pose",
    "rgb",
    "depth",
    "semantic",
    "audio",
    "audio_target",
    "waveform",
];

/// The sensors of one batch and what they share.
pub struct SensorGroup {
    sensors: Vec<Box<dyn Sensor>>,
    engine: Option<Arc<Engine>>,
    views: Option<Arc<SceneViews>>,
}

/// One env's scratch for its group: the sensors' own and the shared frame.
pub struct GroupScratch {
    sensors: Vec<Box<dyn Any + Send>>,
    frame: Option<FrameSlot>,
}

struct FrameSlot {
    /// (scene index, node, heading) the frame shows; `None` before the first render.
    key: Option<(usize, u32, u8)>,
    frame: Frame,
    scratch: RenderScratch,
}

impl SensorGroup {
    /// Builds the sensors `cfg.sensors` over `res`: one engine if any audio sensor is listed,
    /// one renderer if any vision sensor is.
    pub fn new(cfg: &EnvConfig, res: &Resources) -> Result<SensorGroup> {
        let unknown = |other: &str| {
            SimError::config(
                "sensors",
                format!(
                    "unknown sensor `{other}`; expected one of: {}",
                    SENSOR_NAMES.join(", ")
                ),
            )
        };
        let mut engine: Option<Arc<Engine>> = None;
        let mut views: Option<Arc<SceneViews>> = None;
        let mut sensors: Vec<Box<dyn Sensor>> = Vec::with_capacity(cfg.sensors.len());
        for name in &cfg.sensors {
            let sensor: Box<dyn Sensor> = if name == "pose" {
                Box::new(PoseSensor::new())
            } else if let Some(kind) = VisionKind::parse(name) {
                let v = match views.clone() {
                    Some(v) => v,
                    None => {
                        let v = Arc::new(SceneViews::new(&cfg.vision, &res.scenes)?);
                        views = Some(v.clone());
                        v
                    }
                };
                Box::new(VisionSensor::new(kind, v))
            } else if let Some(output) = AudioOutput::parse(name) {
                let e = match engine.clone() {
                    Some(e) => e,
                    None => {
                        let e = Engine::new(&cfg.audio, res.scenes.clone(), res.bank.clone())
                            .map_err(|e| match e {
                                SimError::Audio { field, reason } => {
                                    SimError::audio(field, format!("sensor `{name}`: {reason}"))
                                }
                                e => e,
                            })?;
                        let e = Arc::new(e);
                        engine = Some(e.clone());
                        e
                    }
                };
                Box::new(AudioSensor::new(name, output, e))
            } else {
                return Err(unknown(name));
            };
            sensors.push(sensor);
        }
        Ok(SensorGroup {
            sensors,
            engine,
            views,
        })
    }

    /// The sensors' specs, in config order.
    pub fn specs(&self) -> impl Iterator<Item = &SensorSpec> + '_ {
        self.sensors.iter().map(|s| s.spec())
    }
    pub fn len(&self) -> usize {
        self.sensors.len()
    }
    pub fn is_empty(&self) -> bool {
        self.sensors.is_empty()
    }
    /// The group's acoustic engine (present when an audio sensor is).
    pub fn engine(&self) -> Option<&Engine> {
        self.engine.as_deref()
    }

    /// One env's scratch (call once per env).
    pub fn new_scratch(&self) -> GroupScratch {
        GroupScratch {
            sensors: self.sensors.iter().map(|s| s.new_scratch()).collect(),
            frame: self.views.as_ref().map(|v| FrameSlot {
                key: None,
                frame: v.new_frame(),
                scratch: RenderScratch::default(),
            }),
        }
    }

    /// Writes every sensor's observation of `ctx` into `outs` (one per sensor, in order). The
    /// env's frame is rendered once (and not again while the pose stays the same).
    pub fn observe<'o>(
        &self,
        ctx: &SensorContext<'_>,
        scratch: &mut GroupScratch,
        outs: impl IntoIterator<Item = SensorOut<'o>>,
    ) -> Result<()> {
        let frame = match (&self.views, &mut scratch.frame) {
            (Some(v), Some(slot)) => {
                let key = (ctx.scene_index, ctx.pose.node, ctx.pose.heading);
                if slot.key != Some(key) {
                    slot.key = None;
                    v.render(
                        ctx.scene_index,
                        ctx.position(),
                        ctx.heading_rad(),
                        &mut slot.scratch,
                        &mut slot.frame,
                    )?;
                    slot.key = Some(key);
                }
                Some(&slot.frame)
            }
            _ => None,
        };
        let mut n = 0;
        for ((s, sc), out) in self
            .sensors
            .iter()
            .zip(scratch.sensors.iter_mut())
            .zip(outs)
        {
            s.observe(ctx, frame, sc.as_mut(), out)?;
            n += 1;
        }
        if n != self.sensors.len() {
            return Err(SimError::Internal(format!(
                "{n} output buffers for {} sensors",
                self.sensors.len()
            )));
        }
        Ok(())
    }
}
